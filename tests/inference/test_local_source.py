"""Shapelets plus a local GP patch (nsmass.inference.local_source).

Independent references: the Gaussian marginal density of the data computed directly by
scipy (the evidence's algebra), and images rendered by lenstronomy (its SHAPELETS and
GAUSSIAN profiles and POINT_MASS ray tracing), not by nsmass."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from nsmass.observation.exposure import ImageData
from nsmass.inference.fit import LensLikelihood
from nsmass.inference.local_source import PatchSystem, fit_with_patch, patch_neg2lnz
from nsmass.inference.source import choose_source
from nsmass.model.shapelets import ShapeletBasis
from nsmass.model.source_grid import NodeGrid
from nsmass.model.source_prior import OrderPrior
from nsmass.studies.render import render_lensed, shapelet_source

PIX, THETA, LENS_PIX, BETA, NMAX = 0.004, 0.006, (2.5, -2.5), 0.02, 10
LENS_XY = (LENS_PIX[0] * PIX, LENS_PIX[1] * PIX)


def test_patch_evidence_is_the_gaussian_marginal_density():
    """-2 ln Z (+ ln det N + N ln 2 pi) of 3 shapelet-like amplitudes with a diagonal prior,
    and a 3 x 3 patch with prior sigma^2 R(ell) (no flat amplitude: the density is proper) equals -2 log N(d; 0, N + L S L') from scipy, to 1e-9; sigma -> 0 gives the
    shapelets alone."""
    rng = np.random.default_rng(4)
    n, ks = 40, 3
    patch = NodeGrid(0.0, 0.0, 0.004, 3)
    L = rng.normal(size=(n, ks + patch.size))
    noise = rng.uniform(0.5, 2.0, n)
    d = rng.normal(size=n) * 3
    lam_s = np.array([0.5, 2.0, 4.0])
    sigma, ell = 1.7, 0.006
    w = 1.0 / noise**2
    A, P, dWd = L.T @ (w[:, None] * L), L.T @ (w * d), float(np.sum(w * d * d))
    chol = np.linalg.cholesky(patch.correlation(ell) + 1e-8 * np.eye(patch.size))
    S = np.zeros((ks + patch.size,) * 2)
    S[:ks, :ks] = np.diag(1.0 / lam_s)
    S[ks:, ks:] = sigma**2 * chol @ chol.T
    ref = -2 * multivariate_normal(np.zeros(n), np.diag(noise**2) + L @ S @ L.T).logpdf(d)
    const = np.sum(np.log(noise**2)) + n * np.log(2 * np.pi)
    assert patch_neg2lnz(A, P, dWd, lam_s, ks, chol, sigma) + const == pytest.approx(ref, rel=1e-9)
    ref0 = -2 * multivariate_normal(np.zeros(n), np.diag(noise**2) + L[:, :ks] @ S[:ks, :ks] @ L[:, :ks].T).logpdf(d)
    assert PatchSystem.build(A, P, dWd, lam_s, ks, patch.size).c0 + const == pytest.approx(ref0, rel=1e-9)


def _image(knot):
    """A lenstronomy source in the n_max = 10 basis (coefficients drawn from an order law),
    plus, with ``knot``, a Gaussian of sigma 4 mas and 30 % of the peak one pixel from the
    lens's source-plane position: structure the shapelets cannot hold; no PSF, Gaussian
    noise of 1 % of the peak."""
    b = ShapeletBasis(BETA, NMAX, "triangular")
    a = np.random.default_rng(1).normal(0.0, OrderPrior(300.0, 1.0).sigma(b))
    kw = dict(npix=31, pixscale=PIX, supersample=1, pad_arcsec=0.0)
    img = render_lensed(shapelet_source(a, NMAX, BETA), THETA, LENS_XY, **kw)
    if knot:
        k = render_lensed(("GAUSSIAN", {"amp": 1.0, "sigma": 0.004, "center_x": LENS_XY[0] + 0.004,
                                        "center_y": LENS_XY[1]}), THETA, LENS_XY, **kw)
        img = img + 0.3 * img.max() * k / k.max()
    sig = 1e-2 * img.max()
    data = ImageData(img + np.random.default_rng(11).normal(0, sig, img.shape), np.full(img.shape, sig**2), PIX)
    ch = choose_source(data, LENS_PIX, THETA, n_max=NMAX, beta=BETA)
    shapelets = LensLikelihood(data, ch.basis, LENS_PIX, prior_sigma=ch.prior_sigma, method="direct",
                               theta_e_max=0.012).best_fit(0.003, 0.012, n_grid=12)
    return data, ch, shapelets


def test_the_patch_holds_a_knot_the_shapelets_turn_into_lensing():
    """With the knot the evidence's shapelets put theta_E +2.8 sigma high (reduced chi^2 3.5);
    with the patch (evidence gain 1923 in -2 ln Z) the truth is inside the 68 % interval
    (measured 5.987-6.051 mas); asserted: shapelets > 2 sigma off, gain > 10, truth within 95 %."""
    data, ch, sh = _image(knot=True)
    assert (sh.theta_e - THETA) / sh.sigma_laplace > 2.0
    f = fit_with_patch(data, LENS_PIX, ch.basis, ch.prior, sh.theta_e, (0.003, 0.012))
    assert f.evidence_gain > 10.0
    assert f.interval95[0] < THETA < f.interval95[1]
    assert f.reduced_chi2 == pytest.approx(1.0, abs=0.05)


def test_the_patch_is_not_wanted_where_the_shapelets_hold_the_source():
    """Without the knot the evidence sends the patch's amplitude to its lower bound (gain ~0)
    and theta_E and its 68 % interval are the shapelets' (measured: equal to 1e-9; the interval's
    half-width 59 vs 55 microarcsec)."""
    data, ch, sh = _image(knot=False)
    f = fit_with_patch(data, LENS_PIX, ch.basis, ch.prior, sh.theta_e, (0.003, 0.012))
    assert abs(f.evidence_gain) < 1.0
    assert any("amplitude at the bound" in w for w in f.warnings)
    assert f.theta_e == pytest.approx(sh.theta_e, abs=0.05 * sh.sigma_laplace)
    assert 0.5 * (f.interval68[1] - f.interval68[0]) == pytest.approx(sh.sigma_laplace, rel=0.15)
