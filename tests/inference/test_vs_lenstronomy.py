"""Cross-code check against lenstronomy 1.14 (part of the test environment: it runs in CI).

lenstronomy's source-marginalised log-likelihood is -1/2 of nsmass's -2 ln L up to a
theta_E-independent constant (its shapelet normalisation), so differences between theta_E
values must agree."""

import sys
from pathlib import Path

import numpy as np

import lenstronomy  # noqa: E402,F401  (in environment.lock: a missing install must fail, not skip)

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

from _lenstronomy_ref import lenstronomy_loglike_factory  # noqa: E402

from nsmass.observation.exposure import ImageData  # noqa: E402
from nsmass.inference.fit import LensLikelihood  # noqa: E402
from nsmass.model.pixels import PixelGrid  # noqa: E402
from nsmass.model.shapelets import ShapeletBasis  # noqa: E402
from nsmass.model.simulate import SimulationConfig, simulate  # noqa: E402


def test_theta_e_dependence_matches_lenstronomy():
    cfg = SimulationConfig(theta_e=0.006, lens_pix=(2.5, -1.5), grid=PixelGrid(31, 31, 0.004))
    data = ImageData.from_observation(simulate(cfg, 3))
    ll = lenstronomy_loglike_factory(data.image, np.sqrt(data.variance), 0.004, 8, 0.02, cfg.lens_arcsec)
    lk = LensLikelihood(data, ShapeletBasis(0.02, 8, "triangular"), cfg.lens_pix, method="direct")
    ts = [0.002, 0.006, 0.01]
    offsets = [-2 * ll(t) - float(lk.evaluate(t).neg2lnl) for t in ts]
    assert np.ptp(offsets) < 1e-6


def test_psf_likelihood_matches_lenstronomy_with_the_same_kernel():
    """The PSF-aware likelihood against lenstronomy's PSF('PIXEL') with the same 2-mas Airy
    kernel, supersampled convolution at 2x2 (its whole kernel at the sub-pixel scale) and
    its grid padded by nsmass's PSF radius under the likelihood mask: the direct path to
    1e-6, the convolved fast series to its stated 0.01."""
    from nsmass.model.instrument import Instrument
    from nsmass.model.psf import PSF

    cfg = SimulationConfig(theta_e=0.008, lens_pix=(2.5, -1.5), grid=PixelGrid(21, 21, 0.004), photons=3e6,
                           supersample=6)
    data = ImageData.from_observation(simulate(cfg, 3, psf=lambda s: PSF.airy(30.0, 1.25, s)))
    psf = PSF.airy(30.0, 1.25, 0.002)
    inst = Instrument(cfg.grid, psf)
    ll = lenstronomy_loglike_factory(data.image, np.sqrt(data.variance), 0.004, 6, 0.02, cfg.lens_arcsec,
                                     psf_kernel=psf.kernel, supersampling=2, pad=inst.pad)
    basis = ShapeletBasis(0.02, 6, "triangular")
    ts = [0.003, 0.006, 0.009, 0.012]
    for method, tol in (("direct", 1e-6), ("fast", 0.01)):
        lk = LensLikelihood(data, basis, cfg.lens_pix, method=method, instrument=inst, theta_e_max=0.012)
        offsets = [-2 * ll(t) - float(lk.evaluate(t).neg2lnl) for t in ts]
        assert np.ptp(offsets) < tol, (method, offsets)
