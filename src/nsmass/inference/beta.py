"""Choosing the shapelet scale beta.

* :func:`refregier_beta`: Refregier (2003) ``beta ~ (theta_min theta_max)^(1/2)`` with
  theta_min the pixel and theta_max the field.  For the paper's set-up
  (0.004", 0.284") it is 0.0337"; Tian & Mao quote "beta = 0.03"", i.e. the rule
  rounded to one significant figure, which ``sig=1`` reproduces.
* :func:`evidence_beta`: the beta that maximises the marginal likelihood (evidence) at a
  given theta_E.  The shapelets are orthonormal for every beta, so coefficients keep their
  meaning and a flat prior has the same (improper) volume for every beta at fixed n_max:
  differences of -2 ln L between betas are meaningful.  A proper coefficient prior
  (``prior_sigma``) makes the evidence absolute.
"""

import numpy as np
from scipy.optimize import minimize_scalar

from ..errors import InputError
from ..model.shapelets import ShapeletBasis
from .fit import LensLikelihood

__all__ = ["refregier_beta", "evidence_beta"]


def refregier_beta(pixscale, field, sig=None):
    """``sqrt(pixscale * field)`` (arcsec), optionally rounded to ``sig`` significant figures."""
    if not (pixscale > 0 and field > 0):
        raise InputError(f"pixel scale and field must be > 0 arcsec, got {pixscale}, {field}")
    b = float(np.sqrt(pixscale * field))
    if sig:
        b = float(f"{b:.{int(sig)}g}")
    return b


def evidence_beta(data, lens_pix, theta_e, n_max=21, kind="square", bounds=None, prior_sigma=None, xatol=1e-3):
    """Maximise the evidence over ``ln beta`` at fixed ``theta_e``.

    Returns ``(beta_best, table)`` with ``table`` a list of ``(beta, neg2lnl)`` tried.
    ``bounds`` default: (pixel, field / 2) in arcsec.
    """
    g = data.grid
    lo, hi = bounds if bounds is not None else (g.pixscale, 0.5 * max(g.field))
    if not (0 < lo < hi):
        raise InputError(f"beta bounds must satisfy 0 < lo < hi, got {bounds}")
    tried = []

    def f(logb):
        b = float(np.exp(logb))
        lk = LensLikelihood(data, ShapeletBasis(b, n_max, kind), lens_pix, prior_sigma=prior_sigma,
                            theta_e_max=theta_e * 1.0001)
        try:
            v = float(lk.evaluate(theta_e).neg2lnl)
        except ArithmeticError:
            v = np.inf  # ill-conditioned: this beta cannot be used
        tried.append((b, v))
        return v

    res = minimize_scalar(f, bounds=(np.log(lo), np.log(hi)), method="bounded", options={"xatol": xatol})
    return float(np.exp(res.x)), sorted(tried)
