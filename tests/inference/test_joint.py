"""Several frames of one galaxy: the joint marginal likelihood (issue 10, point 3)."""

import numpy as np
import pytest

from nsmass.observation.exposure import Exposure
from nsmass.errors import InputError
from nsmass.inference.fit import LensLikelihood
from nsmass.inference.joint import JointLikelihood
from nsmass.model.pixels import PixelGrid
from nsmass.model.psf import PSF
from nsmass.model.shapelets import ShapeletBasis
from nsmass.model.simulate import SimulationConfig, SourceProfile, mean_counts, simulate

GRID = PixelGrid(21, 21, 0.004)
BASIS = ShapeletBasis(0.015, 5)
# epoch 1: the lens 2.5 px right, 2.5 px down; epoch 2: it has moved; epoch 3: it has left the frame
LENS = [(2.5, -2.5), (-1.5, 2.5), (30.5, 0.5)]
# the galaxy is not at the central pixel of every frame: pointing offsets [arcsec]
OFFSETS = [(0.0, 0.0), (0.008, -0.004), (-0.004, 0.012)]


def _frames(theta_e=0.006, seeds=(1, 2, 3)):
    out = []
    for z, (ox, oy), s in zip(LENS, OFFSETS, seeds):
        cfg = SimulationConfig(theta_e=theta_e, lens_pix=z, grid=GRID, photons=2e6,
                               source=SourceProfile(cx=ox, cy=oy, r_c=0.008))
        out.append(Exposure.from_observation(simulate(cfg, s)))
    return out


def _numpy_neg2lnl(exposures, theta_e, beta, n_max, prior_sigma=None):
    """-2 ln L of the frames together in plain numpy: the lens equation, orthonormal Hermite
    functions by their recurrence, each frame's normal matrix by a dense product, summed,
    and the Gaussian marginal -- none of nsmass's design, series or marginal code."""
    def herm(u):
        h = [np.pi**-0.25 * np.exp(-0.5 * u * u), np.sqrt(2.0) * u * np.pi**-0.25 * np.exp(-0.5 * u * u)]
        for n in range(1, n_max):
            h.append(np.sqrt(2.0 / (n + 1)) * u * h[n] - np.sqrt(n / (n + 1)) * h[n - 1])
        return np.array(h[: n_max + 1])

    A, P, dWd = 0.0, 0.0, 0.0
    for ex, z, (ox, oy) in zip(exposures, LENS, OFFSETS):
        ny, nx = ex.image.shape
        ps = ex.pixscale
        x, y = np.meshgrid((np.arange(nx) - (nx - 1) / 2) * ps, (np.arange(ny) - (ny - 1) / 2) * ps)
        x, y = x.ravel(), y.ravel()
        dx, dy = x - z[0] * ps, y - z[1] * ps
        r2 = dx * dx + dy * dy
        px, py = x - theta_e**2 * dx / r2 - ox, y - theta_e**2 * dy / r2 - oy
        hx, hy = herm(px / beta), herm(py / beta)
        L = (hx[:, None, :] * hy[None, :, :]).reshape(-1, x.size).T / beta
        w, d = ex.weights.ravel(), ex.clean_image.ravel()
        A = A + L.T @ (L * w[:, None])
        P = P + L.T @ (w * d)
        dWd += float(np.sum(w * d * d))
    logdet_prior = 0.0
    if prior_sigma is not None:
        A = A + np.eye(len(P)) / prior_sigma**2
        logdet_prior = len(P) * np.log(1 / prior_sigma**2)
    return dWd - P @ np.linalg.solve(A, P) + np.linalg.slogdet(A)[1] - logdet_prior


@pytest.mark.parametrize("method", ["fast", "direct"])
def test_joint_marginal_is_the_sum_of_the_frames_normal_matrices(method):
    """Three frames (lens moved, lens off the frame, pointing offsets) against numpy, with
    a coefficient prior applied once."""
    ex = _frames()
    jl = JointLikelihood.from_exposures(ex, BASIS, LENS, source_offsets=OFFSETS, method=method, prior_sigma=50.0)
    for t in (0.004, 0.007):
        ref = _numpy_neg2lnl(ex, t, BASIS.beta, BASIS.n_max, prior_sigma=50.0)
        assert float(jl.evaluate(t).neg2lnl) == pytest.approx(ref, rel=1e-9, abs=1e-6)
    assert jl.dof == 3 * 441 - (36 + 1)
    assert [f.outside for f in jl.frames] == [False, False, True]


def test_one_frame_joint_equals_the_single_frame_likelihood():
    ex = _frames()[0]
    single = LensLikelihood(ex, BASIS, LENS[0])
    joint = JointLikelihood([single])
    for t in (0.003, 0.006):
        assert float(joint.evaluate(t).neg2lnl) == pytest.approx(float(single.evaluate(t).neg2lnl), rel=1e-12)


def test_psf_and_lens_light_fast_joint_equals_direct_joint():
    """Per-frame PSF and one lens flux per frame in which the lens lies (none off the frame):
    the convolved series and the dense design agree on the joint marginal and the fluxes."""
    ex = [e.with_psf(PSF.gaussian(0.008, 0.002)) for e in _frames()]
    fast = JointLikelihood.from_exposures(ex, BASIS, LENS, source_offsets=OFFSETS, lens_light="point")
    direct = JointLikelihood.from_exposures(ex, BASIS, LENS, source_offsets=OFFSETS, lens_light="point",
                                            method="direct")
    assert fast.flags == (True, True, False) and fast.n_linear == 36 + 2
    for t in (0.004, 0.007):
        assert float(fast.evaluate(t).neg2lnl) == pytest.approx(float(direct.evaluate(t).neg2lnl), rel=1e-8)
    # each frame's flux and error: the convolved series and the dense design are two codes for
    # the same normal equations, so they agree to the series' precision (measured ~1e-9 of e)
    for k in (0, 1):
        (ff, fe), (df, de) = fast.lens_flux(0.006, k), direct.lens_flux(0.006, k)
        assert de > 0 and fe == pytest.approx(de, rel=1e-6)
        assert ff == pytest.approx(df, abs=1e-4 * de)
    with pytest.raises(InputError, match="no lens light"):
        fast.lens_flux(0.006, 2)


def _noise_free(theta_e, lens, source):
    cfg = SimulationConfig(theta_e=theta_e, lens_pix=lens, grid=PixelGrid(31, 31, 0.004), photons=3e6, source=source)
    mu = np.asarray(mean_counts(cfg))
    return Exposure(mu, mu + cfg.sky_per_pixel, cfg.grid.pixscale)


def test_two_epochs_are_more_precise_than_either_and_an_unlensed_frame_helps():
    """Noise-free 31x31 frames, theta_E = 6 mas: the joint fit recovers it, and its curvature
    information is at least the sum of the frames' (the Schur complement of the shared
    coefficients is superadditive); an unlensed frame of the same galaxy -- no theta_E
    information of its own -- still sharpens the lensed one by pinning the source."""
    basis = ShapeletBasis(0.02, 8)
    src = SourceProfile(r_c=0.008)
    lens = [(2.5, -2.5), (-3.5, 1.5), (25.5, 0.5)]
    ex = [_noise_free(0.006, z, src) for z in lens]
    singles = [LensLikelihood(e, basis, z).best_fit(0.002, 0.012) for e, z in zip(ex[:2], lens[:2])]
    both = JointLikelihood.from_exposures(ex[:2], basis, lens[:2]).best_fit(0.002, 0.012)
    assert both.theta_e == pytest.approx(0.006, rel=0.01)
    info = [1 / r.sigma_laplace**2 for r in singles]
    assert 1 / both.sigma_laplace**2 >= 0.98 * sum(info)
    with_unlensed = JointLikelihood.from_exposures([ex[0], ex[2]], basis, [lens[0], lens[2]]).best_fit(0.002, 0.012)
    assert with_unlensed.theta_e == pytest.approx(0.006, rel=0.01)
    assert with_unlensed.sigma_laplace < 0.95 * singles[0].sigma_laplace


def test_bad_joint_input_is_refused():
    ex = _frames()
    with pytest.raises(InputError, match="3 frames need 3 lens positions"):
        JointLikelihood.from_exposures(ex, BASIS, LENS[:2])
    with pytest.raises(InputError, match="outside every frame"):
        JointLikelihood.from_exposures(ex[:1], BASIS, [(40.5, 0.5)])
    a = LensLikelihood(ex[0], BASIS, LENS[0])
    b = LensLikelihood(ex[1], ShapeletBasis(0.02, 5), LENS[1])
    with pytest.raises(InputError, match="different shapelet basis"):
        JointLikelihood([a, b])
    c = LensLikelihood(ex[1], BASIS, LENS[1], prior_sigma=10.0)
    with pytest.raises(InputError, match="different coefficient prior"):
        JointLikelihood([a, c])
    with pytest.raises(InputError, match="outside"):  # one frame alone: the lens must be on it
        LensLikelihood(ex[2], BASIS, LENS[2])
