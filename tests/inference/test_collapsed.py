"""The collapsed model's log-density is the foundation's marginal likelihood (+ priors)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpyro.infer.util import log_density
from scipy import stats

from nsmass.observation.exposure import ImageData
from nsmass.inference.collapsed import CollapsedLikelihood, collapsed_lens_model
from nsmass.inference.fit import LensLikelihood
from nsmass.inference.marginal import data_constant, marginal_likelihood
from nsmass.model import PixelGrid, ShapeletBasis
from nsmass.model.bayes import LensModelSpec
from nsmass.model.design import lensed_design
from nsmass.model.priors import DistancePrior, LensPrior, SkyPrior, StrengthPrior
from nsmass.model.simulate import SimulationConfig, simulate

GRID = PixelGrid(31, 31, 0.004)
BASIS = ShapeletBasis(0.02, 8)
SIGMA = 300.0


@pytest.fixture(scope="module")
def obs():
    cfg = SimulationConfig(theta_e=0.005, lens_pix=(2.5, -2.5), grid=GRID, photons=1e6, sky_ratio=3.0)
    return simulate(cfg, 4)


def _direct_neg2lnl(counts, var, lens_pix, theta_e, sky):
    x, y = GRID.coordinates()
    L = lensed_design(jnp.asarray(x.ravel()), jnp.asarray(y.ravel()), BASIS, lens_pix[0] * GRID.pixscale,
                      lens_pix[1] * GRID.pixscale, theta_e)
    return float(marginal_likelihood(L, jnp.asarray(counts.ravel() - sky), jnp.asarray(1.0 / var.ravel()),
                                     jnp.full(BASIS.size, SIGMA**-2.0)).neg2lnl)


def test_fixed_lens_known_sky_equals_foundation_direct_marginal(obs):
    counts, var = np.asarray(obs.raw), np.asarray(obs.variance)
    sky = float(obs.sky)
    spec = LensModelSpec(GRID, BASIS, SIGMA, LensPrior(2.5, -2.5), StrengthPrior(), sky=sky)
    lk = CollapsedLikelihood(spec, counts, var)
    assert lk.fast
    direct = LensLikelihood(ImageData(counts - sky, var, GRID.pixscale), BASIS, (2.5, -2.5), prior_sigma=SIGMA,
                            method="direct")
    const = data_constant(var)
    for theta in (0.003, 0.005, 0.008):
        lp, _ = log_density(collapsed_lens_model, (), {"spec": spec, "likelihood": lk}, {"theta_e": theta})
        want = -0.5 * (float(direct.evaluate(theta).neg2lnl) + const) + stats.uniform.logpdf(theta, 0, 0.02)
        assert float(lp) == pytest.approx(want, abs=1e-3)  # the fast path's |Delta(-2lnL)| < 2e-3 (foundation test)


def test_sampled_sky_enters_the_fast_path_exactly(obs):
    counts, var = np.asarray(obs.raw), np.asarray(obs.variance)
    sky0 = float(obs.sky)
    spec = LensModelSpec(GRID, BASIS, SIGMA, LensPrior(2.5, -2.5), StrengthPrior(), sky=SkyPrior(sky0, 20.0))
    lk = CollapsedLikelihood(spec, counts, var)
    for sky in (sky0 - 35.0, sky0 + 12.0):
        got = float(lk(0.005, 0.01, -0.01, sky).neg2lnl)
        assert got == pytest.approx(_direct_neg2lnl(counts, var, (2.5, -2.5), 0.005, sky), abs=2e-3)
        lp, _ = log_density(collapsed_lens_model, (), {"spec": spec, "likelihood": lk}, {"theta_e": 0.005, "sky": sky})
        prior = stats.uniform.logpdf(0.005, 0, 0.02) + stats.truncnorm.logpdf(
            sky, -sky0 / 20.0, np.inf, loc=sky0, scale=20.0)
        assert float(lp) == pytest.approx(-0.5 * (got + data_constant(var)) + prior, rel=1e-12)


def test_free_lens_matches_the_direct_marginal(obs):
    counts, var = np.asarray(obs.raw), np.asarray(obs.variance)
    sky = float(obs.sky)
    spec = LensModelSpec(GRID, BASIS, SIGMA, LensPrior(2.5, -2.5, 0.5), StrengthPrior(),
                         DistancePrior.lognormal(1700.0, 0.2), sky=sky)
    lk = CollapsedLikelihood(spec, counts, var)
    assert not lk.fast
    params = {"theta_e": 0.0045, "lens_x": 2.2, "lens_y": -2.9, "distance": 1500.0}
    lp, _ = log_density(collapsed_lens_model, (), {"spec": spec, "likelihood": lk}, params)
    prior = (stats.uniform.logpdf(0.0045, 0, 0.02) + stats.norm.logpdf(2.2, 2.5, 0.5) + stats.norm.logpdf(-2.9, -2.5, 0.5)
             + stats.lognorm.logpdf(1500.0, 0.2, scale=1700.0))
    want = -0.5 * (_direct_neg2lnl(counts, var, (2.2, -2.9), 0.0045, sky) + data_constant(var)) + prior
    assert float(lp) == pytest.approx(want, rel=1e-12)


def test_theta_beyond_the_validated_range_has_zero_density(obs):
    counts, var = np.asarray(obs.raw), np.asarray(obs.variance)
    spec = LensModelSpec(GRID, BASIS, SIGMA, LensPrior(2.5, -2.5), StrengthPrior("theta_e", 0.0, 0.01),
                         sky=float(obs.sky))
    lk = CollapsedLikelihood(spec, counts, var)
    assert float(lk.log_likelihood(0.0101, 0.01, -0.01, float(obs.sky))) == -np.inf
    assert np.isfinite(float(lk.log_likelihood(0.0099, 0.01, -0.01, float(obs.sky))))
    g = jax.grad(lambda t: lk.log_likelihood(t, 0.01, -0.01, float(obs.sky)))(0.005)
    assert np.isfinite(float(g))


def test_a_free_lens_through_a_psf_warns_of_the_dense_paths_cost(obs):
    """Free lens + PSF: the dense design at every gradient.  The warning's estimate is the
    benchmark's 0.54 s (71 x 71 x 484, no PSF) scaled by pixels x sub-pixels^2 x shapelets:
    961 x 4 x 81 -> 0.069 s, over the 0.05 s threshold; 9 shapelets (0.0077 s) stay quiet."""
    import re
    import warnings

    from nsmass.model.instrument import Instrument
    from nsmass.model.psf import PSF

    counts, var = np.asarray(obs.raw), np.asarray(obs.variance)
    inst = Instrument(GRID, PSF.gaussian(0.008, 0.002))
    assert inst.supersample == 2

    def build(basis):
        spec = LensModelSpec(GRID, basis, SIGMA, LensPrior(2.5, -2.5, 0.3), StrengthPrior(), sky=float(obs.sky),
                             instrument=inst)
        with warnings.catch_warnings(record=True) as got:
            warnings.simplefilter("always")
            CollapsedLikelihood(spec, counts, var)
        return [str(w.message) for w in got if "rebuilds the" in str(w.message)]

    (msg,) = build(BASIS)
    assert "through a PSF" in msg and "--model full" in msg and "961 x 81" in msg
    est = float(re.search(r"~([0-9.e-]+) s each", msg).group(1))
    assert est == pytest.approx(0.54 * 961 * 4 * 81 / (5041 * 484), rel=0.02)
    assert build(ShapeletBasis(0.02, 2)) == []
