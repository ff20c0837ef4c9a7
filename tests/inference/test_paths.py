"""Every fast path against the dense direct path it approximates, where it is hardest:
lens positions near the field's edge and corner, a mask, a coefficient prior, the paper's
data-dependent variance, the fixed-variance Cholesky tables -- and the guards that stop
the fast path from answering outside the range it was built for."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsmass.observation.exposure import ImageData
from nsmass.errors import InputError
from nsmass.inference.collapsed import CollapsedLikelihood, strength_range
from nsmass.inference.fit import LensLikelihood, near_count
from nsmass.inference.expansion import near_pixels, near_radius
from nsmass.inference.montecarlo import CampaignSpec, ZeroCountError, _make_batch_fn, campaign_bytes, run_campaign
from nsmass.inference.optimize import minimise_parabolic
from nsmass.model.bayes import LensModelSpec
from nsmass.model.pixels import PixelGrid
from nsmass.model.priors import LensPrior, StrengthPrior
from nsmass.model.shapelets import ShapeletBasis
from nsmass.model.simulate import SimulationConfig, simulate

GRID = PixelGrid(21, 21, 0.004)
BASIS = ShapeletBasis(0.02, 5)
ATOL = 0.01  # the fast path's stated accuracy in -2 ln L


def _data(lens_pix, seed=2, mask=False):
    cfg = SimulationConfig(theta_e=0.006, lens_pix=lens_pix, grid=GRID, photons=2e6)
    obs = simulate(cfg, seed)
    m = None
    if mask:
        m = np.zeros(GRID.shape, bool)
        m[2:5, 14:18] = True  # a bad-column patch
        m[10, 10] = True
    return ImageData(np.asarray(obs.image), np.asarray(obs.variance), GRID.pixscale, mask=m), cfg


@pytest.mark.parametrize("lens_pix", [(9.5, -9.5), (-9.5, 0.5), (6.5, 8.5)])
@pytest.mark.parametrize("mask, prior", [(False, None), (True, 50.0)])
def test_fast_equals_direct_near_the_edge_with_mask_and_prior(lens_pix, mask, prior):
    data, _ = _data(lens_pix, mask=mask)
    ts = np.array([0.001, 0.004, 0.008, 0.012])
    fast = LensLikelihood(data, BASIS, lens_pix, prior_sigma=prior, theta_e_max=0.012)
    direct = LensLikelihood(data, BASIS, lens_pix, prior_sigma=prior, method="direct")
    f, cf = fast.scan(ts)
    g, cg = direct.scan(ts)
    np.testing.assert_allclose(f, g, rtol=0, atol=ATOL)
    np.testing.assert_allclose(cf, cg, rtol=0, atol=ATOL)


def test_fast_path_refuses_beyond_its_range_and_rebuilds_when_asked():
    data, cfg = _data((2.5, -2.5))
    fast = LensLikelihood(data, BASIS, cfg.lens_pix, theta_e_max=0.006)
    direct = LensLikelihood(data, BASIS, cfg.lens_pix, method="direct")
    # the raw jitted function gives NaN beyond the built range, never a wrong number
    assert np.isnan(float(fast.neg2lnl_fn(jnp.asarray(0.006 * 1.6))))
    assert np.isfinite(float(fast.neg2lnl_fn(jnp.asarray(0.006))))
    # evaluate() rebuilds for a larger theta_E and then agrees with the direct path
    v = float(fast.evaluate(0.006 * 2.4).neg2lnl)
    assert fast.theta_e_max == pytest.approx(0.006 * 2.4)
    assert v == pytest.approx(float(direct.evaluate(0.006 * 2.4).neg2lnl), abs=ATOL)


def test_collapsed_likelihood_guards_its_range_and_drops_the_cap_with_a_free_lens():
    from nsmass.inference.nuts import _model_and_kwargs
    from nsmass.inference.fit import FitResult

    data, cfg = _data((2.5, -2.5))
    counts = np.asarray(data.image) + 100.0
    fixed = LensModelSpec(GRID, BASIS, 1e3, LensPrior(2.5, -2.5), StrengthPrior("theta_e", 0.0, 0.02), sky=100.0)
    lk = CollapsedLikelihood(fixed, counts, data.variance, theta_max=0.008)
    with pytest.raises(InputError, match="beyond the range"):
        lk(0.01, 0.01, -0.01, 100.0)
    assert np.isnan(float(jax.jit(lambda t: lk(t, 0.01, -0.01, 100.0).neg2lnl)(0.01)))
    fit = FitResult(0.006, 2e-4, 2e-4, 2e-4, 0.0, 0.0, 1)
    _, _, capped = _model_and_kwargs(fixed, counts, "collapsed", data.variance, fit)
    assert capped.theta_max == pytest.approx(0.006 + 12 * 2e-4)
    # a free lens: its Taylor-expanded series gets twice the headroom (its posterior can be
    # wider); through a PSF it takes the dense path, which has no range limit, and no cap
    free = fixed.replace(lens=LensPrior(2.5, -2.5, 0.3))
    _, _, wider = _model_and_kwargs(free, counts, "collapsed", data.variance, fit)
    assert wider.theta_max == pytest.approx(0.006 + 2 * 12 * 2e-4)
    from nsmass.model.instrument import Instrument
    from nsmass.model.psf import PSF

    blurred = free.replace(instrument=Instrument(GRID, PSF.gaussian(0.008, 0.002)))
    _, _, uncapped = _model_and_kwargs(blurred, counts, "collapsed", data.variance, fit)
    assert uncapped.theta_max == strength_range(blurred) == 0.02


def test_free_lens_series_equals_the_dense_path():
    """The free-lens collapsed likelihood (far-field tables Taylor-expanded to 4th order in
    the lens offset) against the dense design at lens positions across its whole allowed
    disc (6 prior sd = 0.6 pixel), three theta_E and a sky offset: |Delta(-2 ln L)| < 2e-3
    (measured 4.5e-4 on 31x31 pixels, 81 shapelets); beyond the disc the density is zero."""
    from nsmass.model.design import telescope_design
    from nsmass.inference.marginal import normal_equations, solve_normal

    grid, basis = PixelGrid(31, 31, 0.004), ShapeletBasis(0.02, 8)
    cfg = SimulationConfig(theta_e=0.006, lens_pix=(2.5, -2.5), grid=grid, photons=3e6)
    obs = simulate(cfg, 1)
    counts, sky = np.asarray(obs["raw"], float), float(obs["sky"])
    spec = LensModelSpec(grid, basis, 1e4, LensPrior(2.5, -2.5, 0.1), StrengthPrior("theta_e", 0.0, 0.02), sky=sky)
    lk = CollapsedLikelihood(spec, counts, theta_max=0.009)
    assert lk.delta_max == pytest.approx(0.6 * 0.004)
    w = jnp.asarray(1.0 / np.maximum(counts, 1.0).ravel())
    prior = lk.prior

    @jax.jit
    def dense(t, zx, zy, s):
        d = jnp.asarray(counts.ravel()) - s
        A, P = normal_equations(telescope_design(grid, basis, zx, zy, t), d, w)
        return solve_normal(A, P, jnp.sum(w * d * d), prior).neg2lnl

    fast = jax.jit(lambda t, zx, zy, s: lk(t, zx, zy, s).neg2lnl)
    z0 = np.array(grid.pix_to_arcsec(2.5, -2.5))
    worst = 0.0
    for t in (0.004, 0.006, 0.0085):
        for ang in (0.3, 2.0, 4.1):
            for r in (0.0, 0.5, 1.0):
                zx, zy = z0 + r * lk.delta_max * np.array([np.cos(ang), np.sin(ang)])
                worst = max(worst, abs(float(fast(t, zx, zy, sky + 3.0)) - float(dense(t, zx, zy, sky + 3.0))))
    assert worst < 2e-3
    zx, zy = z0 + 1.01 * lk.delta_max * np.array([1.0, 0.0])
    assert float(lk.log_likelihood(0.006, zx, zy, sky)) == -np.inf


def test_curvature_probe_stays_inside_the_bracket():
    calls = []

    def f(t):  # a parabola with its minimum beyond the bracket's upper end; NaN outside it
        calls.append(t)
        return jnp.where(t <= 1.0 + 1e-12, ((t - 1.2) / 0.05) ** 2, jnp.nan)

    t, fmin, h = jax.jit(lambda: minimise_parabolic(f, 0.5, 1.0, 7, 4))()
    assert float(t) == pytest.approx(1.0, abs=0.02)
    assert float(h) == pytest.approx(2 / 0.05**2, rel=1e-6)  # exact for a parabola
    # grid, steps and stencil share one copy of f in the program (the one to compile)
    program = str(jax.make_jaxpr(lambda: minimise_parabolic(lambda t: jnp.cosh(t - 0.7), 0.5, 1.0, 7, 4))())
    assert program.count("cosh") == 1


def test_parabolic_minimiser_returns_its_best_points_aux():
    """``has_aux``: the aux of the evaluation at the returned point; the point itself
    against a brute-force search of the same function."""
    def f(t):
        return ((t - 0.7) / 0.05) ** 2 + 0.1 * jnp.sin(40 * t), jnp.cos(3 * t)

    t, fmin, h, aux = jax.jit(lambda: minimise_parabolic(f, 0.5, 1.0, 9, 6, has_aux=True))()
    assert float(aux) == pytest.approx(np.cos(3 * float(t)), rel=1e-12)
    assert float(fmin) == pytest.approx(float(f(t)[0]), rel=1e-12)
    ts = np.linspace(0.5, 1.0, 500001)
    vals = ((ts - 0.7) / 0.05) ** 2 + 0.1 * np.sin(40 * ts)
    assert float(t) == pytest.approx(ts[np.argmin(vals)], abs=2e-4)  # ~0.004 of the curvature width


def test_near_field_memory_estimate_bounds_the_real_count():
    big = PixelGrid(71, 71, 0.004)
    b = ShapeletBasis(0.03, 21)
    for tmax in (0.005, 0.01, 0.02):
        r = near_radius(tmax, b.beta, b.n_max, 0.7, pixscale=big.pixscale)
        actual = near_pixels(big, 0.01, -0.01, r).size
        assert actual <= near_count(big, tmax, b) <= 1.3 * actual + 20, tmax
    assert near_count(big, 0.02, b) >= 3072  # the count the old npix/4 estimate (1261) missed


# ------------------------------------------------------------------ campaign routes
def _spec(**kw):
    base = dict(sim=SimulationConfig(theta_e=0.006, lens_pix=(8.5, -7.5), grid=GRID, photons=2e6), basis=BASIS,
                bracket=(0.003, 0.009), seed=3)
    return CampaignSpec(**{**base, **kw})


@pytest.mark.parametrize("variance", ["data", "model"])
def test_campaign_fast_routes_equal_the_direct_route(variance):
    """The paper's data-dependent variance (series rebuilt per realisation) and the fixed-
    variance Cholesky tables, each against the dense design matrix on the same draws."""
    keys = jnp.stack([jax.random.fold_in(jax.random.PRNGKey(3), i) for i in range(4)])
    fast = [np.asarray(a) for a in _make_batch_fn(_spec(variance=variance))(keys)]
    direct = [np.asarray(a) for a in _make_batch_fn(_spec(variance=variance, method="direct"))(keys)]
    sigma = np.sqrt(2 / direct[2])
    # the tables locate the minimum by a parabola on a 96-point grid: 2 % of sigma
    np.testing.assert_allclose(fast[0], direct[0], rtol=0, atol=0.02 * sigma.min())
    np.testing.assert_allclose(fast[2], direct[2], rtol=0.05)


def test_campaign_prior_is_used_and_matches_the_direct_route():
    keys = jnp.stack([jax.random.PRNGKey(5)])
    flat = float(_make_batch_fn(_spec())(keys)[1][0])
    fast = [float(np.asarray(a)[0]) for a in _make_batch_fn(_spec(prior_sigma=20.0))(keys)[:3]]
    direct = [float(np.asarray(a)[0]) for a in _make_batch_fn(_spec(prior_sigma=20.0, method="direct"))(keys)[:3]]
    assert fast[1] != pytest.approx(flat, abs=1.0)  # a tight prior changes -2 ln L
    assert fast[0] == pytest.approx(direct[0], abs=0.02 * np.sqrt(2 / direct[2]))
    assert fast[1] == pytest.approx(direct[1], abs=ATOL)


def test_zero_counts_with_the_raw_count_variance_are_named():
    spec = _spec(sim=SimulationConfig(theta_e=0.006, lens_pix=(2.5, -2.5), grid=GRID, photons=300.0, sky_ratio=0.0))
    with pytest.raises(ZeroCountError, match="--variance model"):
        run_campaign(spec, 1, progress=False)


def test_campaign_memory_estimate_counts_the_tables():
    paper = CampaignSpec(bracket=(0.0025, 0.0075), variance="model")
    # 96 Cholesky tables of 484^2 float64 alone are 180 MB
    assert campaign_bytes(paper) > 96 * 484**2 * 8
    assert campaign_bytes(CampaignSpec(bracket=(0.0025, 0.0075))) < campaign_bytes(paper)


# ---------------------------------------------------------------- the convolved fast series
def _airy(scale):
    from nsmass.model.psf import PSF

    return PSF.airy(30.0, 1.25, scale)


@pytest.mark.parametrize("lens_pix, light, mask, prior", [
    ((2.5, -2.5), None, False, None),
    ((9.5, -9.5), "point", True, None),  # the corner: the window and the PSF leave the field
    ((-6.5, 3.5), "point", False, 50.0),
])
def test_psf_fast_series_equals_the_psf_direct_path(lens_pix, light, mask, prior):
    """The convolved far-field series + exact near window against the dense PSF-aware design
    (the same instrument operator applied column by column): |Delta(-2 ln L)| <= 0.01."""
    from nsmass.model.instrument import Instrument

    data, _ = _data(lens_pix, mask=mask)
    inst = Instrument(GRID, _airy(GRID.pixscale / 2))
    ts = np.array([0.002, 0.005, 0.009, 0.012])
    kw = dict(prior_sigma=prior, instrument=inst, lens_light=light)
    fast = LensLikelihood(data, BASIS, lens_pix, theta_e_max=0.012, **kw)
    direct = LensLikelihood(data, BASIS, lens_pix, method="direct", **kw)
    f, cf = fast.scan(ts)
    g, cg = direct.scan(ts)
    np.testing.assert_allclose(f, g, rtol=0, atol=ATOL)
    np.testing.assert_allclose(cf, cg, rtol=0, atol=ATOL)
    # and the raw function refuses beyond its range (NaN), as the unconvolved series does
    assert np.isnan(float(fast.neg2lnl_fn(jnp.asarray(0.012 * 1.5))))


@pytest.mark.parametrize("psf, supersample", [("airy", 2), ("airy", 4), ("gaussian", 2), (None, 2)])
def test_near_response_is_the_instrument_operator_on_each_near_sub_pixel(psf, supersample):
    """Each row of the near response ``R`` (a gather of the kernel's box sums) is the detector
    image, on the window's pixels, of one unit near sub-pixel through the instrument's own
    operator (block means and the FFT convolution): 4-mas pixels, an Airy kernel on 2-mas
    cells (4x4 sub-pixels: two per cell, then two cells per pixel), a Gaussian, none."""
    from nsmass.inference.expansion_psf import near_response, near_window
    from nsmass.model.instrument import Instrument
    from nsmass.model.psf import PSF

    kernel = {"airy": _airy(0.002), "gaussian": PSF.gaussian(0.008, 0.002), None: None}[psf]
    inst = Instrument(GRID, kernel, supersample=supersample)
    zx, zy = GRID.pix_to_arcsec(9.5, -9.5)  # the corner: the window leaves the field
    win = near_window(inst, zx, zy, near_radius(0.012, BASIS.beta, BASIS.n_max, 0.7, pixscale=GRID.pixscale))
    R = near_response(inst, win)
    sub, out_img = np.asarray(win.sub_idx), np.asarray(win.out_img)
    rows = np.linspace(0, sub.size - 1, 12).astype(int)
    unit = np.zeros((rows.size, inst.n_sub))
    unit[np.arange(rows.size), sub[rows]] = 1.0
    images = np.asarray(inst.apply(jnp.asarray(unit.reshape((rows.size,) + inst.sub_shape))))
    want = images.reshape(rows.size, -1)[:, out_img]
    # to the FFT's rounding, ~eps log2(N) of the largest value (the operator's FFTs have ~10^5 points)
    np.testing.assert_allclose(R[rows], want, rtol=0, atol=50 * np.finfo(float).eps * np.abs(want).max())
    assert np.abs(want).max() > 0


def test_psf_fast_series_reduces_to_the_pixel_series_without_a_psf():
    """With no PSF (the instrument is the identity) the lens's light alone sends the fast
    path through the convolved series: its -2 ln L equals the direct path with lens light."""
    data, cfg = _data((2.5, -2.5))
    ts = np.array([0.003, 0.006, 0.010])
    lit = LensLikelihood(data, BASIS, cfg.lens_pix, theta_e_max=0.010, lens_light="point")
    assert lit._through_instrument
    np.testing.assert_allclose(lit.scan(ts)[0], LensLikelihood(data, BASIS, cfg.lens_pix, method="direct",
                                                               lens_light="point").scan(ts)[0], rtol=0, atol=ATOL)


@pytest.mark.parametrize("variance", ["data", "model"])
def test_campaign_through_a_psf_fast_equals_direct(variance):
    """Campaigns through the J-band PSF: the convolved fast series (built per realisation)
    against the PSF-aware dense design on the same draws."""
    psf = _airy(GRID.pixscale / 2)
    spec = dict(sim=SimulationConfig(theta_e=0.006, lens_pix=(2.5, -2.5), grid=GRID, photons=2e6, supersample=5),
                basis=BASIS, bracket=(0.003, 0.009), variance=variance, seed=4, psf=psf, sim_psf=_airy)
    keys = jnp.stack([jax.random.fold_in(jax.random.PRNGKey(6), i) for i in range(3)])
    fast = [np.asarray(a) for a in _make_batch_fn(CampaignSpec(method="fast", **spec))(keys)]
    direct = [np.asarray(a) for a in _make_batch_fn(CampaignSpec(method="direct", **spec))(keys)]
    sigma = np.sqrt(2 / direct[2])
    np.testing.assert_allclose(fast[0], direct[0], rtol=0, atol=0.02 * sigma.min())
    np.testing.assert_allclose(fast[1], direct[1], rtol=0, atol=ATOL)


def test_campaigns_one_after_another_keep_one_convolved_series_alive(monkeypatch):
    """A campaign through a PSF holds its convolved far-field terms (GBs at the paper's size
    with a halo kernel); run after another it must let the previous one's go once the kept
    campaigns' bytes pass the cache's budget -- with eight kept regardless of size,
    `reproduce telescope` grew to 24 GB over eight campaigns and was killed.  Small campaigns
    stay compiled side by side (a grid alternating two configurations compiles each once)."""
    import gc

    from nsmass.inference import montecarlo

    psf = _airy(GRID.pixscale / 2)

    def series_arrays():
        gc.collect()
        return [a for a in jax.live_arrays() if a.ndim == 3 and a.shape[1] == BASIS.size and a.shape[2] > 100]

    specs = [CampaignSpec(sim=SimulationConfig(theta_e=0.006, lens_pix=lens, grid=GRID, photons=2e6, supersample=5),
                          basis=BASIS, bracket=(0.003, 0.009), seed=4, psf=psf, sim_psf=_airy)
             for lens in ((2.5, -2.5), (3.5, 1.5))]
    _make_batch_fn.cache_clear()
    before = len(series_arrays())
    # a budget with room for one of them: the first is let go when the second is built
    monkeypatch.setattr(montecarlo, "BATCH_CACHE_BYTES", campaign_bytes(specs[1]))
    for spec in specs:
        _make_batch_fn(spec)
    assert len(series_arrays()) - before <= 1
    assert _make_batch_fn.cache_info().currsize == 1
    # room for both: both stay, and asking again for either compiles nothing (a rebuilt PSF
    # of the same kernel is the same campaign)
    monkeypatch.setattr(montecarlo, "BATCH_CACHE_BYTES", 2 * max(campaign_bytes(s) for s in specs))
    _make_batch_fn(specs[0])
    misses = _make_batch_fn.cache_info().misses
    again = [CampaignSpec(**{**vars(s), "psf": _airy(GRID.pixscale / 2)}) for s in specs]
    assert again[0].psf is not psf and again[0] == specs[0]
    for spec in again[::-1]:
        _make_batch_fn(spec)
    assert _make_batch_fn.cache_info().misses == misses and _make_batch_fn.cache_info().currsize == 2
    _make_batch_fn.cache_clear()


def test_campaign_with_lens_light_fast_equals_direct():
    """Images with 2e4 photons of lens light through the J PSF, fitted with the point as one
    more amplitude: the convolved fast series against the dense design on the same draws."""
    psf = _airy(GRID.pixscale / 2)
    spec = dict(sim=SimulationConfig(theta_e=0.006, lens_pix=(2.5, -2.5), grid=GRID, photons=2e6, supersample=5,
                                     lens_flux=2e4),
                basis=BASIS, bracket=(0.003, 0.009), seed=4, psf=psf, sim_psf=_airy, lens_light="point")
    keys = jnp.stack([jax.random.fold_in(jax.random.PRNGKey(7), i) for i in range(3)])
    fast = [np.asarray(a) for a in _make_batch_fn(CampaignSpec(method="fast", **spec))(keys)]
    direct = [np.asarray(a) for a in _make_batch_fn(CampaignSpec(method="direct", **spec))(keys)]
    np.testing.assert_allclose(fast[0], direct[0], rtol=0, atol=0.02 * np.sqrt(2 / direct[2]).min())
    np.testing.assert_allclose(fast[1], direct[1], rtol=0, atol=ATOL)
