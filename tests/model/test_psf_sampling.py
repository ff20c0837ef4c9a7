"""A PSF given finer than the fit needs, resampled (nsmass.model.psf_sampling): against the
analytically integrated presets and against a fit at the given sampling of an image that
lenstronomy rendered with it."""

import numpy as np
import pytest

from nsmass.observation.exposure import ImageData
from nsmass.inference.fit import LensLikelihood
from nsmass.model.psf import PSF
from nsmass.model.psf_sampling import MIN_CELLS_PER_PIXEL, coarsest_sampling, resample
from nsmass.model.shapelets import ShapeletBasis
from nsmass.model.bands import adaptive_optics as band_psf
from nsmass.studies.render import render_lensed, shapelet_source


def _centre_diff(a, b):
    h = min(a.shape[0], b.shape[0])
    i, j = (a.shape[0] - h) // 2, (b.shape[0] - h) // 2
    return float(np.max(np.abs(a[i:i + h, i:i + h] - b[j:j + h, j:j + h])) / b.max())


def test_resampling_matches_the_analytic_cell_integrals():
    """A Gaussian (FWHM 10 mas) given at 0.8 mas, resampled to 2 and 4/3 mas, against the
    preset integrated over those cells (5 x 5 sub-cells): within 0.1 % of the peak (measured
    0.06 %); flux and centre kept."""
    fine = PSF.gaussian(0.01, 0.0008)
    for scale in (0.002, 0.004 / 3):
        r = resample(fine, scale)
        assert r.scale == scale and r.size % 2 == 1
        assert _centre_diff(r.kernel, PSF.gaussian(0.01, scale).kernel) < 1e-3
        x = (np.arange(r.size) - r.half) * scale
        assert abs(np.sum(r.kernel.sum(axis=0) * x)) < 1e-12 and r.kernel.sum() == pytest.approx(1.0)


def test_coarsest_sampling_of_the_30m_psfs():
    """J, H and K given at 0.8 mas for 4-mas pixels: resampled to 4/3 mas (3 x 3, the floor)
    with their point-source images within 1 % of the given ones; an effective PSF and one
    already at 2 cells per pixel are left alone."""
    for band in "JHK":
        psf, info = coarsest_sampling(band_psf(band, 0.0008, half_arcsec=0.05), 0.004)
        assert info["k"] == MIN_CELLS_PER_PIXEL and psf.scale == pytest.approx(0.004 / 3)
        assert info["tried"][-1]["epsf_max_diff"] < 0.01 and "rule" in info
    eff = PSF(PSF.gaussian(0.012, 0.004).kernel, 0.004, "effective")
    assert coarsest_sampling(eff, 0.004) == (eff, None)
    two = PSF.gaussian(0.01, 0.002)
    assert coarsest_sampling(two, 0.004)[0] is two


def test_theta_e_at_the_coarsest_sampling_matches_the_given_one():
    """A shapelet source rendered by lenstronomy through the H PSF at 0.8 mas (5 x 5
    sub-pixels, whole kernel, padded), noise-free at 2e6 photons over sky 8680 per pixel:
    the fit through the resampled PSF on 3 x 3 sub-pixels finds the theta_E of the fit at
    the given 0.8 mas on 5 x 5 to 0.1 sigma (measured -0.05; on 2 x 2 it is +0.19)."""
    rng = np.random.default_rng(3)
    basis = ShapeletBasis(0.02, 6, "triangular")
    a = rng.normal(0, 1, basis.size) * (1.0 + np.add(*basis.indices)) ** -1.0
    a[0] = 3.0
    fine = band_psf("H", 0.0008, half_arcsec=0.04)
    img = render_lensed(shapelet_source(a, 6, 0.02), 0.010, (0.010, -0.010), npix=21, kernel=fine.kernel,
                        supersample=5, pad_arcsec=0.05)
    mu = img / img.sum() * 2e6
    fits = {}
    for label, psf in (("given", fine), ("coarsest", coarsest_sampling(fine, 0.004)[0])):
        lk = LensLikelihood(ImageData(mu, mu + 8680.0, 0.004, psf=psf), basis, (2.5, -2.5), method="direct",
                            theta_e_max=0.014)
        fits[label] = lk.best_fit(0.006, 0.014, n_grid=9)
    g, c = fits["given"], fits["coarsest"]
    assert abs(c.theta_e - g.theta_e) < 0.1 * g.sigma_laplace
