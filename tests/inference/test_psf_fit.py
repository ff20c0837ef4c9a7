"""theta_E with a 30-m diffraction-limited PSF: unbiased to ~1 % when the fit carries the PSF and
the pixel response, biased when it does not -- on images of the paper's galaxy rendered by
lenstronomy 1.14 (``nsmass.studies.render``: the field padded by 0.1", 6 x 6 sub-pixels, the
whole Airy kernel convolved at 0.67 mas; the galaxy a 0.5-mas stamp lenstronomy interpolates),
so no code is shared with the fit (the default fast path, its far-field series convolved
once and an exact near window, checked against the dense PSF-aware design in test_paths.py,
samples the sky on 2x2 sub-pixels and convolves a 2-mas Airy kernel with its own JAX FFT).
The lens-light tests below use nsmass's simulator, whose independent route (6x6 ray tracing,
its own Airy rendering, scipy's convolution) agrees with lenstronomy's image of the same
galaxy to 2e-4 of the peak."""

from pathlib import Path

import jax
import numpy as np
import pytest

from nsmass.observation.exposure import ImageData
from nsmass.inference.fit import LensLikelihood
from nsmass.model.pixels import PixelGrid
from nsmass.model.instrument import Instrument
from nsmass.model.psf import PSF
from nsmass.model.shapelets import ShapeletBasis
from nsmass.model.simulate import SimulationConfig, mean_counts, simulate

GRID = PixelGrid(21, 21, 0.004)
THETA = 0.008
N = 12

GALAXIES = Path(__file__).resolve().parents[1] / "data" / "galaxies"  # a copy of ../shared's


def airy(scale):  # TMT-like aperture, J band: lambda/D = 8.6 mas, about two 4-mas pixels
    return PSF.airy(30.0, 1.25, scale)


def lenstronomy_counts(cfg, sub=6):
    """Expected galaxy counts of ``cfg``'s image (the paper's galaxy, lens, photons) rendered
    by lenstronomy through the J-band Airy kernel at pixscale / ``sub``."""
    from nsmass.model.simulate import SourceProfile
    from nsmass.studies.render import render_lensed, stamp_source

    h, n = 0.0005, 1001  # the galaxy's stamp: 0.5-mas cells (its core radius is 8 mas) over 0.5"
    ax = (np.arange(n) - n // 2) * h
    source = stamp_source(np.asarray(SourceProfile()(*np.meshgrid(ax, ax))), n * h)
    lens = tuple(float(v) for v in cfg.lens_arcsec)
    pix = cfg.grid.pixscale
    img = render_lensed(source, cfg.theta_e, lens, npix=cfg.grid.nx, pixscale=pix, kernel=airy(pix / sub).kernel,
                        supersample=sub)
    unlensed = render_lensed(source, 1e-9, lens, npix=cfg.grid.nx, pixscale=pix, supersample=sub)
    return img * (cfg.photons / unlensed.sum())  # cfg.photons of unlensed light in the field, as the simulator


@pytest.fixture(scope="module")
def rendered():
    """``(config, expected galaxy counts)``: the paper's galaxy behind the lens, by lenstronomy."""
    pytest.importorskip("lenstronomy")
    cfg = SimulationConfig(theta_e=THETA, lens_pix=(2.5, -2.5), grid=GRID, photons=3e6)
    return cfg, lenstronomy_counts(cfg)


@pytest.fixture(scope="module")
def fits(rendered):
    cfg, mu = rendered
    sky = cfg.sky_per_pixel
    inst = Instrument(GRID, airy(GRID.pixscale / 2))
    basis = ShapeletBasis(0.02, 6)
    rng = np.random.default_rng(21)
    with_psf, without = [], []
    for _ in range(N):
        raw = rng.poisson(mu + sky).astype(float)
        data = ImageData(raw - sky, raw, GRID.pixscale, sky=float(sky))  # sigma^2 = raw counts (the paper)
        with_psf.append(LensLikelihood(data, basis, cfg.lens_pix, instrument=inst, theta_e_max=0.013)
                        .best_fit(0.003, 0.013, n_grid=10))
        without.append(LensLikelihood(data, basis, cfg.lens_pix, theta_e_max=0.013).best_fit(0.0015, 0.013,
                                                                                              n_grid=10))
    return with_psf, without


def test_fit_with_the_psf_is_unbiased(fits):
    t = np.array([f.theta_e for f in fits[0]])
    se = t.std(ddof=1) / np.sqrt(t.size)
    print(f"with the PSF: mean {t.mean():.5f} +- {se:.5f} (true {THETA})")
    # Not exactly unbiased, and not the renderer's doing: over 60 realisations of these
    # lenstronomy images (numpy default_rng(21)) the mean is +1.12 +- 0.30 % high, as it was
    # (+1.09 +- 0.30 %) over 60 of nsmass's simulator's images, whose mean image is lenstronomy's
    # to 2e-4 of the peak -- about half of one fit's error (1.9 %), against -37 % without the
    # PSF (these 12).  The cause is the flat-prior marginal's Occam term: it grows with the basis (n_max 8:
    # +2.6 +- 0.5 % on the simulator's first 40) and is measured noise-free in
    # test_noise_free_refit_shift_is_the_occam_term; the fit's sky on 3 x 3 sub-pixels takes
    # +0.3 % of it (+0.74 +- 0.30 % on the simulator's 60).  Stated in docs/telescope.md.
    assert abs(t.mean() - THETA) < 3 * se + 0.015 * THETA, (t.mean(), se)
    # and its curvature error describes the scatter (N = 12: the std is known to ~20 %)
    sig = np.median([f.sigma_laplace for f in fits[0]])
    assert t.std(ddof=1) == pytest.approx(sig, rel=0.5)


def test_fit_without_the_psf_is_biased_low(fits):
    t = np.array([f.theta_e for f in fits[1]])
    se = t.std(ddof=1) / np.sqrt(t.size)
    print(f"without a PSF: mean {t.mean():.5f} +- {se:.5f} (true {THETA})")
    assert t.mean() < THETA - 5 * se, (t.mean(), se)


LENS_FLUX = 2e4  # photons from the lens: ~0.7 % of the galaxy's, ~4 sigma of the sky noise in the core
N_LIGHT = 10


@pytest.fixture(scope="module")
def lens_light_fits(rendered):
    """The same lenstronomy images plus light from the lens, drawn by lenstronomy's own
    point-source rendering through the same kernel (``nsmass.studies.realgal._point``);
    fitted with and without the point."""
    from nsmass.studies.realgal import _point

    cfg, galaxy = rendered
    sub = 6
    lx, ly = (float(v) for v in cfg.lens_arcsec)
    mu = galaxy + LENS_FLUX * _point(airy(GRID.pixscale / sub), GRID.nx, lx, ly, sub)
    sky = cfg.sky_per_pixel
    inst = Instrument(GRID, airy(GRID.pixscale / 2))
    basis = ShapeletBasis(0.02, 6)  # as above
    rng = np.random.default_rng(5)
    out = []
    for _ in range(N_LIGHT):
        raw = rng.poisson(mu + sky).astype(float)
        data = ImageData(raw - sky, raw, GRID.pixscale, sky=float(sky))
        lk = LensLikelihood(data, basis, cfg.lens_pix, instrument=inst, lens_light="point", theta_e_max=0.013)
        f = lk.best_fit(0.003, 0.013, n_grid=10)
        dark = LensLikelihood(data, basis, cfg.lens_pix, instrument=inst, theta_e_max=0.013).best_fit(
            0.001, 0.013, n_grid=10)
        out.append((f, lk.lens_flux(f.theta_e, f.sigma_laplace), dark))
    return out


def test_lens_light_modelled_gives_unbiased_theta_and_flux(lens_light_fits):
    t = np.array([f.theta_e for f, _, _ in lens_light_fits])
    flux = np.array([fl[0] for _, fl, _ in lens_light_fits])
    err = np.median([fl[1] for _, fl, _ in lens_light_fits])
    se_t, se_f = t.std(ddof=1) / np.sqrt(N_LIGHT), flux.std(ddof=1) / np.sqrt(N_LIGHT)
    print(f"lens light modelled: theta {t.mean():.5f} +- {se_t:.5f}, flux {flux.mean():.0f} +- {se_f:.0f} "
          f"(true {LENS_FLUX:.0f}), quoted flux error {err:.0f}, scatter {flux.std(ddof=1):.0f}")
    assert abs(t.mean() - THETA) < 3 * se_t
    # the flux to 10 %, and within 3 se of that band: at n_max = 6 the galaxy's 8-mas core is a little
    # under-fitted and the point can take part of the residual (measured: -2.1 +- 3.2 % on these
    # draws; -6 % on nsmass's simulator's earlier ones)
    assert abs(flux.mean() - LENS_FLUX) < 0.1 * LENS_FLUX + 3 * se_f
    # the quoted flux error (theta_E's uncertainty included) describes the scatter
    assert flux.std(ddof=1) == pytest.approx(err, rel=0.5)


def test_lens_light_ignored_biases_theta_low(lens_light_fits):
    t = np.array([d.theta_e for _, _, d in lens_light_fits])
    se = t.std(ddof=1) / np.sqrt(N_LIGHT)
    print(f"lens light ignored: theta {t.mean():.5f} +- {se:.5f} (true {THETA})")
    assert t.mean() < THETA - 5 * se


@pytest.fixture(scope="module")
def real_galaxy_fits():
    """A real galaxy (HST/ACS F814W, AEGIS 14886, GalSim's test stamps in ../shared): sky
    pedestal removed, smoothed by 1 stamp pixel, scaled so its 156-pixel stamp spans 0.3" --
    the 84-mas box holds its bulge and inner structure -- lensed on 6x6 sub-pixels and
    convolved with the simulator's own Airy rendering."""
    from nsmass.observation.io import read_real_galaxy
    from nsmass.model.sources import from_stamp

    stamp, meta = read_real_galaxy(GALAXIES / "AEGIS_F814w_catalog.fits", 1)
    src = from_stamp(stamp, 0.3, sky=meta["NOISE_MEAN"], smooth_pix=1.0, name=f"AEGIS {meta['IDENT']}")
    cfg = SimulationConfig(theta_e=THETA, lens_pix=(2.5, -2.5), grid=GRID, photons=3e6, supersample=6, source=src)
    mu = mean_counts(cfg, psf=airy)
    inst = Instrument(GRID, airy(GRID.pixscale / 2))
    basis = ShapeletBasis(0.02, 6)
    out = []
    for i in range(N_LIGHT):
        data = ImageData.from_observation(simulate(cfg, jax.random.fold_in(jax.random.PRNGKey(8), i), mu=mu))
        out.append((LensLikelihood(data, basis, cfg.lens_pix, instrument=inst, theta_e_max=0.013)
                    .best_fit(0.003, 0.013, n_grid=10),
                    LensLikelihood(data, basis, cfg.lens_pix, theta_e_max=0.013).best_fit(0.0015, 0.013, n_grid=10)))
    return out


def test_real_galaxy_through_the_psf_refits_its_own_simulation(real_galaxy_fits):
    """A consistency check, not a bias measurement: these images come from nsmass's own
    simulator, which shares the deflection and the PSF rendering with the fit (real galaxies
    rendered by lenstronomy: tests/studies/test_realgal_coverage.py and ``nsmass reproduce
    realgal``).  Measured: theta_E = 0.00801 +- 0.00002 with the PSF (reduced chi^2 ~3.8: 49
    shapelets do not hold all of a real galaxy's structure at 3e6 photons); ignoring the PSF
    it is far off."""
    t = np.array([f.theta_e for f, _ in real_galaxy_fits])
    se = t.std(ddof=1) / np.sqrt(t.size)
    dark = np.array([g.theta_e for _, g in real_galaxy_fits])
    print(f"real galaxy: with the PSF {t.mean():.5f} +- {se:.5f}, without {dark.mean():.5f} (true {THETA}); "
          f"reduced chi2 {np.mean([f.reduced_chi2 for f, _ in real_galaxy_fits]):.2f}")
    assert abs(t.mean() - THETA) < 3 * se
    # the curvature error describes the scatter of real-galaxy fits too
    assert t.std(ddof=1) == pytest.approx(np.median([f.sigma_laplace for f, _ in real_galaxy_fits]), rel=0.5)
    assert abs(dark.mean() - THETA) > 20 * se


def test_noise_free_refit_shift_is_the_occam_term():
    """``noise_free_refit``: the best-fit model, noise-free, refitted.  Its residual chi^2 is
    lowest at the first fit's theta_E by construction, so the shift must be the marginal
    likelihood's Occam term, to first order ``-(d ln det A/d theta) sigma^2 / 2`` -- the slope
    of (-2 ln L - chi^2) from a scan, an independent route.  Through a Strehl-0.4 PSF at 10^6
    photons it is ~0.75 sigma (measured: shift 0.736 sigma, first order 0.782)."""
    strehl = lambda s: PSF.strehl_mix(airy(s), 0.4, 0.06)  # noqa: E731
    cfg = SimulationConfig(theta_e=THETA, lens_pix=(2.5, -2.5), grid=GRID, photons=1e6, supersample=4)
    mu = np.asarray(mean_counts(cfg, psf=strehl))
    data = ImageData(mu, mu + cfg.sky_per_pixel, GRID.pixscale)
    lk = LensLikelihood(data, ShapeletBasis(0.02, 6), cfg.lens_pix, instrument=Instrument(GRID, strehl(0.002)),
                        theta_e_max=0.016)
    f = lk.best_fit(0.002, 0.016, n_grid=12)
    r = lk.noise_free_refit(f.theta_e, 0.002, 0.016)
    ts = f.theta_e + np.linspace(-0.3, 0.3, 7) * f.sigma_laplace
    n2, c2 = lk.scan(ts)
    first_order = -np.polyfit(ts, n2 - c2, 1)[0] * f.sigma_laplace**2 / 2
    shift = r.theta_e - f.theta_e
    print(f"noise-free fit {f.theta_e:.6f} (true {THETA}), refit shift {shift / f.sigma_laplace:+.3f} sigma, "
          f"first order {first_order / f.sigma_laplace:+.3f} sigma")
    assert shift > 0.3 * f.sigma_laplace  # a real effect here, not a rounding
    assert shift == pytest.approx(first_order, rel=0.15)
    # and the simulator's own noise-free image is fitted high by more than the refit shows
    # (the bias falls with theta_E; at the truth it is larger than at the biased best fit)
    assert f.theta_e - THETA > shift
