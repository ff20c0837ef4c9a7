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

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize_scalar

from ..errors import IllConditionedError, InputError
from ..memory import require_memory
from ..model.design import design_bytes, through_bytes
from ..model.pixels import validate_lens
from ..model.shapelets import ShapeletBasis
from .fit import prior_precision
from .marginal import check_conditioning, solve_normal
from .source import normal_at_beta, normal_static

__all__ = ["refregier_beta", "evidence_beta"]


def refregier_beta(pixscale, field, sig=None):
    """``sqrt(pixscale * field)`` (arcsec), optionally rounded to ``sig`` significant figures."""
    if not (pixscale > 0 and field > 0):
        raise InputError(f"pixel scale and field must be > 0 arcsec, got {pixscale}, {field}")
    b = float(np.sqrt(pixscale * field))
    if sig:
        b = float(f"{b:.{int(sig)}g}")
    return b


@partial(jax.jit, static_argnames=("n1", "n2", "n_max", "instrument"))
def _neg2lnl_at_beta(beta, x, y, d, w, zx, zy, theta_e, prior, *, n1, n2, n_max, instrument=None):
    """Dense-path -2 ln L with beta a traced argument: one compilation serves every beta.
    With an instrument, ``x, y`` are its sub-pixel samples and the design goes through it."""
    A, P, dWd = normal_at_beta(beta, x, y, d, w, zx, zy, theta_e, None, n1=n1, n2=n2, n_max=n_max,
                               instrument=instrument)
    r = solve_normal(A, P, dWd, prior)
    return r.neg2lnl, r.rcond


def evidence_beta(data, lens_pix, theta_e, n_max=21, kind="square", bounds=None, prior_sigma=None, xatol=1e-3,
                  progress=False, return_bounds=False, instrument=None):
    """Maximise the evidence over ``ln beta`` at fixed ``theta_e``.

    ``instrument``: a :class:`~nsmass.model.instrument.Instrument` or a PSF (default: the
    image's own PSF, if it carries one) -- the evidence of the model the fit will use.

    Returns ``(beta_best, table)`` with ``table`` a list of ``(beta, neg2lnl)`` tried
    (and the bounds used, with ``return_bounds``).  ``bounds`` default: (pixel,
    field / 2) in arcsec.  A result at a bound is not a maximum: the caller must say so.
    """
    from tqdm.auto import tqdm

    g = data.grid
    lo, hi = bounds if bounds is not None else (g.pixscale, 0.5 * max(g.field))
    if not (0 < lo < hi):
        raise InputError(f"beta bounds must satisfy 0 < lo < hi, got {bounds}")
    if not (np.isfinite(theta_e) and theta_e > 0):
        raise InputError(f"theta_E must be > 0 arcsec, got {theta_e!r}")
    tried = []
    bar = tqdm(disable=not progress, desc="beta (evidence)", unit="beta")
    # one evaluation per beta: the dense path (one design matrix) is cheaper than the fast
    # path's series, which only pays off over many theta_E; beta is traced, so one
    # compilation serves the whole search
    probe = ShapeletBasis(lo, n_max, kind)
    require_memory(design_bytes(g.npix, probe.size), f"the evidence search ({probe.size} shapelets on {g.npix} "
                                                      "pixels)", "lower n_max")
    from ..model.instrument import instrument_for

    inst = instrument_for(data, instrument)
    if inst is not None:
        require_memory(through_bytes(inst, probe.size), f"the evidence search through the PSF "
                       f"({probe.size} shapelets on {inst.n_sub} sub-pixels)", "lower n_max")
    px, py = validate_lens(g, lens_pix)
    zx, zy = g.pix_to_arcsec(px, py)
    xx, yy = g.coordinates() if inst is None else inst.sub_coordinates()
    args = (jnp.asarray(xx.ravel()), jnp.asarray(yy.ravel()), jnp.asarray(data.clean_image.ravel()),
            jnp.asarray(data.weights.ravel()), zx, zy, float(theta_e), prior_precision(prior_sigma, probe))
    static = normal_static(probe, inst)

    def f(logb):
        b = float(np.exp(logb))
        v, rc = _neg2lnl_at_beta(b, *args, **static)
        try:
            check_conditioning(rc)
            v = float(v)
        except IllConditionedError:
            v = np.inf  # ill-conditioned: this beta cannot be used
        tried.append((b, v))
        bar.update(1)
        return v

    try:
        res = minimize_scalar(f, bounds=(np.log(lo), np.log(hi)), method="bounded", options={"xatol": xatol})
    finally:
        bar.close()
    out = (float(np.exp(res.x)), sorted(tried))
    return out + ((float(lo), float(hi)),) if return_bounds else out
