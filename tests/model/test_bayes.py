"""The NumPyro lens model against independent computations: scipy log-pmfs, the
simulator, the analytic prior-predictive moments and astropy's mass conversion."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from astropy import constants as const
from astropy import units as u
from numpyro import handlers
from numpyro.infer import Predictive
from numpyro.infer.util import log_density
from scipy import stats

from nsmass.errors import InputError
from nsmass.model import PixelGrid, ShapeletBasis
from nsmass.model.bayes import LensModelSpec, default_coef_sigma, lens_model
from nsmass.model.design import lensed_design, telescope_design
from nsmass.model.image import lensed_image, telescope_image
from nsmass.model.priors import (DistancePrior, LensPrior, SkyPrior, StrengthPrior, mass_from_theta_e_jax,
                                 theta_e_from_mass_jax)
from nsmass.model.simulate import SimulationConfig, mean_counts, simulate

GRID = PixelGrid(21, 21, 0.004)
BASIS = ShapeletBasis(0.015, 4)


def _spec(**kw):
    base = dict(grid=GRID, basis=BASIS, coef_sigma=50.0, lens=LensPrior(2.5, -2.5, 0.4),
                distance=DistancePrior.gaussian(160.0, 16.0), sky=SkyPrior(1000.0, 30.0))
    base.update(kw)
    return LensModelSpec(**base)


def test_lensed_image_matches_design_matrix_product():
    x, y = (jnp.asarray(v) for v in GRID.coordinates())
    for kind in ("square", "triangular"):
        b = ShapeletBasis(0.015, 6, kind)
        a = jax.random.normal(jax.random.PRNGKey(3), (b.size,))
        want = lensed_design(x.ravel(), y.ravel(), b, 0.01, -0.01, 0.005) @ a
        got = lensed_image(x, y, b, a, 0.01, -0.01, 0.005).ravel()
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(want))))


def test_telescope_image_is_the_design_through_the_telescope_times_the_amplitudes():
    """One pass of the coefficients' image through the PSF and pixel response, plus the lens's
    light, equals the design built column by column times ``[coef, flux]`` (the misfit's model)."""
    from nsmass.model.instrument import Instrument
    from nsmass.model.psf import PSF

    inst = Instrument(GRID, PSF.airy(30.0, 1.25, 0.004 / 3, obscuration=0.3, half=20))
    b = ShapeletBasis(0.015, 6, "triangular")
    a = np.random.default_rng(5).normal(0.0, 10.0, b.size)
    for instrument, flux in ((inst, 300.0), (inst, None), (None, 50.0)):
        L = telescope_design(GRID, b, 0.01, -0.01, 0.005, instrument, None if flux is None else "point")
        want = np.asarray(L) @ (a if flux is None else np.r_[a, flux])
        got = np.asarray(telescope_image(GRID, b, jnp.asarray(a), 0.01, -0.01, 0.005, instrument, flux)).ravel()
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_full_log_density_equals_hand_written_scipy_sum():
    spec = _spec()
    rng = np.random.default_rng(0)
    coef = rng.normal(0, 2, BASIS.size)
    params = {"coef": coef, "theta_e": 0.006, "distance": 171.0, "lens_x": 2.3, "lens_y": -2.7, "sky": 990.0}
    counts = rng.poisson(1000.0, GRID.shape).astype(float)
    lp, _ = log_density(lens_model, (), {"spec": spec, "data": counts}, params)
    x, y = GRID.coordinates()
    L = np.asarray(lensed_design(jnp.asarray(x.ravel()), jnp.asarray(y.ravel()), BASIS, 2.3 * 0.004, -2.7 * 0.004,
                                 0.006))
    rate = L @ coef + 990.0
    d = spec.distance
    want = (stats.poisson.logpmf(counts.ravel(), rate).sum()
            + stats.norm.logpdf(coef, 0, 50.0).sum()
            + stats.uniform.logpdf(0.006, 0.0, 0.02)
            + stats.truncnorm.logpdf(171.0, -d.value / d.error, np.inf, loc=d.value, scale=d.error)
            + stats.norm.logpdf(2.3, 2.5, 0.4) + stats.norm.logpdf(-2.7, -2.5, 0.4)
            + stats.truncnorm.logpdf(990.0, -1000.0 / 30.0, np.inf, loc=1000.0, scale=30.0))
    assert np.all(rate > 0)
    assert float(lp) == pytest.approx(want, rel=1e-12, abs=1e-8)


def test_masked_pixels_drop_out_of_the_log_density():
    mask = np.zeros(GRID.shape, bool)
    mask[3:6, 4:9] = True
    spec_m = _spec(mask=mask)
    rng = np.random.default_rng(1)
    params = {"coef": rng.normal(0, 2, BASIS.size), "theta_e": 0.005, "distance": 160.0, "lens_x": 2.5,
              "lens_y": -2.5, "sky": 1000.0}
    counts = rng.poisson(1000.0, GRID.shape).astype(float)
    lp_m, _ = log_density(lens_model, (), {"spec": spec_m, "data": counts}, params)
    counts_nan = counts.copy()
    counts_nan[mask] = np.nan  # whatever is under the mask must not matter
    lp_nan, _ = log_density(lens_model, (), {"spec": spec_m, "data": counts_nan}, params)
    lp_full, tr = log_density(lens_model, (), {"spec": _spec(), "data": counts}, params)
    rate = np.asarray(tr["model_image"]["value"]) + 1000.0
    assert float(lp_m) == pytest.approx(float(lp_nan), rel=1e-14)
    assert float(lp_full - lp_m) == pytest.approx(stats.poisson.logpmf(counts[mask], rate[mask]).sum(), rel=1e-11)


def test_predictive_at_the_simulators_parameters_reproduces_its_image_statistics():
    """Coefficients = the shapelet projection of the simulator's (unlensed) source; the
    model's images then have the simulator's per-pixel mean and Poisson variance."""
    grid = PixelGrid(31, 31, 0.004)
    cfg = SimulationConfig(theta_e=0.005, lens_pix=(2.5, -2.5), grid=grid, photons=2e6, sky_ratio=2.0)
    basis = ShapeletBasis(0.02, 16)
    # least-squares shapelet coefficients of the unlensed simulator image (theta_E -> 0)
    unl = np.asarray(mean_counts(cfg, theta_e=1e-9)).ravel()
    x, y = (jnp.asarray(v.ravel()) for v in grid.coordinates())
    B = np.asarray(basis.evaluate(x, y))
    coef = np.linalg.lstsq(B, unl, rcond=None)[0]
    spec = LensModelSpec(grid, basis, default_coef_sigma(unl, grid.pixscale), LensPrior(2.5, -2.5),
                         StrengthPrior(), sky=float(cfg.sky_per_pixel))
    n = 400
    pred = Predictive(handlers.condition(lens_model, {"coef": coef, "theta_e": 0.005}), num_samples=n,
                      return_sites=["counts", "model_image"])
    out = pred(jax.random.PRNGKey(0), spec=spec)
    draws = np.asarray(out["counts"])
    sims = np.stack([np.asarray(simulate(cfg, jax.random.PRNGKey(100 + i))["raw"]) for i in range(n)])
    expected = np.asarray(mean_counts(cfg)) + cfg.sky_per_pixel
    model_mean = np.asarray(out["model_image"][0]) + cfg.sky_per_pixel
    # the shapelet truncation of the cuspy source is a small fraction of the pixel noise
    assert np.sqrt(np.mean((model_mean - expected) ** 2 / expected)) < 0.15
    for imgs, mean in ((draws, model_mean), (sims, expected)):
        z = (imgs.mean(0) - mean) / np.sqrt(mean / n)  # per-pixel mean, in standard errors
        assert abs(z.mean()) < 0.1 and 0.9 < z.std() < 1.1
        ratio = imgs.var(0, ddof=1) / mean  # Poisson: variance = mean; sd of the ratio ~ sqrt(2/n)
        assert abs(np.median(ratio) - 1) < 0.03
    t_model, t_sim = draws.sum((1, 2)), sims.sum((1, 2))  # total counts: same mean and scatter
    assert abs(t_model.mean() - t_sim.mean()) < 4 * np.sqrt(t_sim.var() * 2 / n)
    assert t_model.std() / t_sim.std() == pytest.approx(1.0, abs=0.2)


def test_prior_predictive_moments_match_the_analytic_values():
    """coef ~ N(0, s^2): E[counts] = sky, Var[counts_i] = sky + s^2 sum_k L_ik^2."""
    s = 20.0
    spec = LensModelSpec(GRID, BASIS, s, LensPrior(2.5, -2.5), StrengthPrior(), sky=5000.0)
    n = 4000
    pred = Predictive(handlers.condition(lens_model, {"theta_e": 0.005}), num_samples=n, return_sites=["counts"])
    draws = np.asarray(pred(jax.random.PRNGKey(1), spec=spec)["counts"]).reshape(n, -1)
    x, y = GRID.coordinates()
    L = np.asarray(lensed_design(jnp.asarray(x.ravel()), jnp.asarray(y.ravel()), BASIS, 0.01, -0.01, 0.005))
    var = 5000.0 + s**2 * (L**2).sum(1)
    z = (draws.mean(0) - 5000.0) / np.sqrt(var / n)
    assert abs(z.mean()) < 0.15 and 0.85 < z.std() < 1.15
    assert np.median(draws.var(0, ddof=1) / var) == pytest.approx(1.0, abs=0.03)


@pytest.mark.parametrize("mass, d_pc, approx", [(1.4, 160.0, 0.0084), (1.4, 1700.0, 0.0026)])
def test_mass_conversion_against_astropy(mass, d_pc, approx):
    want = (np.sqrt(4 * const.G * mass * const.M_sun / (const.c**2 * d_pc * u.pc)).decompose() * u.rad).to(u.arcsec)
    got = float(theta_e_from_mass_jax(mass, d_pc))
    assert got == pytest.approx(want.value, rel=1e-12)
    assert got == pytest.approx(approx, rel=0.03)  # the rounded values
    assert float(mass_from_theta_e_jax(got, d_pc)) == pytest.approx(mass, rel=1e-12)
    # finite source distance: theta_E^2 = 4GM/c^2 (D_S - D_L)/(D_L D_S)
    d_s = 1e9
    want_s = want.value * np.sqrt((d_s - d_pc) / d_s)
    assert float(theta_e_from_mass_jax(mass, d_pc, d_s)) == pytest.approx(want_s, rel=1e-12)


def test_mass_parametrisation_derives_theta_e():
    spec = _spec(strength=StrengthPrior.mass(0.1, 5.0))
    tr = handlers.trace(handlers.seed(lens_model, 0)).get_trace(spec=spec)
    m, d = float(tr["mass"]["value"]), float(tr["distance"]["value"])
    assert float(tr["theta_e"]["value"]) == pytest.approx(float(theta_e_from_mass_jax(m, d)), rel=1e-14)
    assert tr["mass"]["type"] == "sample" and tr["theta_e"]["type"] == "deterministic"


def test_parallax_prior_gives_distance_in_pc():
    spec = _spec(distance=DistancePrior.parallax(6.25, 0.1))
    tr = handlers.trace(handlers.seed(lens_model, 0)).get_trace(spec=spec)
    assert float(tr["distance"]["value"]) == pytest.approx(1000.0 / float(tr["parallax"]["value"]), rel=1e-14)


@pytest.mark.parametrize("make, match", [
    (lambda: DistancePrior.gaussian(-160.0, 16.0), "distance must be finite and > 0"),
    (lambda: DistancePrior.gaussian(160.0, 0.0), r"distance error \(pc\) must be finite and > 0"),
    (lambda: DistancePrior.parallax(-1.0, 0.5), "non-positive parallax"),
    (lambda: DistancePrior.lognormal(1700.0, np.inf), "fractional distance error"),
    (lambda: LensPrior(2.5, -2.5, -1.0), "lens position error"),
    (lambda: _spec(lens=LensPrior(40.0, 0.5, 1.0)), "outside the 21x21 field"),
    (lambda: _spec(lens=LensPrior(2.0, -2.0, 0.0)), "pixel centre"),
    (lambda: _spec(coef_sigma=0.0), "coefficient prior sigma"),
    (lambda: _spec(strength=StrengthPrior.mass(), distance=None), "needs a distance prior"),
    (lambda: _spec(source_distance_pc=200.0), "not well behind the lens"),
    (lambda: StrengthPrior("theta_e", 0.01, 0.005), "lo < hi"),
    (lambda: SkyPrior(1000.0, 0.0), "sky prior sd"),
    (lambda: _spec(likelihood="gaussian"), "needs a variance map"),
])
def test_improper_or_inconsistent_priors_are_refused(make, match):
    with pytest.raises(InputError, match=match):
        make()


def test_wide_distance_prior_warns():
    with pytest.warns(UserWarning, match="very wide"):
        DistancePrior.parallax(1.0, 0.8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        DistancePrior.parallax(6.0, 0.3)
