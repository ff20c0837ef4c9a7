"""The frames' joint prior in the NumPyro model (:class:`nsmass.model.frames.FramesPrior`):
draws of the lens positions have the covariance they were given (the positions tied by a
pulsar's timing errors), registration offsets have their prior sd and move a sky-placed
lens with its frame; the galaxy's shift is the basis centre moved."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpyro.infer import Predictive

from nsmass.errors import InputError
from nsmass.model import PixelGrid, ShapeletBasis
from nsmass.model.bayes import LensModelSpec, frame_image
from nsmass.model.frames import FramesPrior, sample_frame_lenses
from nsmass.model.instrument import Instrument
from nsmass.model.priors import LensPrior, StrengthPrior
from nsmass.model.psf import PSF

GRID = PixelGrid(15, 15, 0.004)
BASIS = ShapeletBasis(0.012, 3)
N = 20000


def _specs(sig=(0.3, 0.4)):
    return [LensModelSpec(GRID, BASIS, 100.0, LensPrior(x, -1.5, s), StrengthPrior("theta_e", 0.0, 0.02))
            for x, s in zip((1.5, -2.5), sig)]


def _draws(specs, prior, seed=0):
    out = Predictive(lambda: sample_frame_lenses(specs, prior), num_samples=N)(jax.random.PRNGKey(seed))
    return {k: np.asarray(v) for k, v in out.items()}


def _check_cov(x, cov):
    """Sample covariance within 5 standard errors of ``cov``, element by element."""
    s = np.cov(x, rowvar=False)
    se = np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov**2) / x.shape[0])
    assert np.all(np.abs(s - cov) < 5 * se + 1e-12), np.max(np.abs(s - cov) / (se + 1e-12))


def test_lens_draws_have_the_given_covariance():
    rng = np.random.default_rng(1)
    m = rng.normal(size=(4, 4))
    cov = 0.05 * (m @ m.T) + 0.01 * np.eye(4)
    specs = _specs()
    d = _draws(specs, FramesPrior(lens_cov=cov))
    x = np.concatenate([d["lens_x"], d["lens_y"]], axis=1)
    assert np.all(np.abs(x.mean(0) - [1.5, -2.5, -1.5, -1.5]) < 5 * np.sqrt(np.diag(cov) / N))
    _check_cov(x, cov)
    # a singular covariance (one direction perfectly correlated) is fine: a symmetric root
    v = np.array([1.0, 1.0, 0.5, 0.5])
    sing = 0.04 * np.outer(v, v)
    d = _draws(specs, FramesPrior(lens_cov=sing), seed=2)
    x = np.concatenate([d["lens_x"], d["lens_y"]], axis=1)
    # x_1, x_2 move together; y_1 with half of x_1 (to the sqrt(eps) x scale of the zero
    # eigenvalues' rounding: 1e-7 pixels)
    np.testing.assert_allclose(x[:, 1] - x[:, 0], -4.0, atol=1e-7)
    np.testing.assert_allclose(x[:, 2] + 1.5, 0.5 * (x[:, 0] - 1.5), atol=1e-7)
    assert np.std(x[:, 0]) == pytest.approx(0.2, rel=0.03)
    # default: independent, each frame's own sigma
    d = _draws(specs, None, seed=3)
    x = np.concatenate([d["lens_x"], d["lens_y"]], axis=1)
    _check_cov(x, np.diag([0.09, 0.16, 0.09, 0.16]))


def test_registration_offsets_have_their_prior_and_move_a_sky_placed_lens():
    specs = _specs()
    cov = np.diag([0.01, 0.02, 0.01, 0.02])
    for moves in (False, True):
        d = _draws(specs, FramesPrior(lens_cov=cov, registration_sigma_pix=0.7, registration_moves_lens=moves), seed=4)
        assert d["reg_x"].shape == (N, 1)
        r = np.concatenate([d["reg_x"], d["reg_y"]], axis=1)
        _check_cov(r, 0.49 * np.eye(2))
        lens = np.concatenate([d["lens_x"], d["lens_y"]], axis=1)
        shift = np.concatenate([np.zeros((N, 1)), d["reg_x"], np.zeros((N, 1)), d["reg_y"]], axis=1)
        own = lens - shift if moves else lens  # frame 1 is the reference: never shifted
        _check_cov(own, cov)
        c = np.corrcoef(lens[:, 1], d["reg_x"][:, 0])[0, 1]
        assert (c > 0.9) if moves else (abs(c) < 0.05)


@pytest.mark.parametrize("psf", [None, "gauss"])
def test_source_shift_is_the_galaxy_moved(psf):
    """``frame_image(..., source_shift=s)`` equals the image of the basis centred at
    ``centre + s``, with and without a PSF (the instrument's sub-pixel route)."""
    spec = _specs()[0]
    if psf:
        spec = spec.replace(instrument=Instrument(GRID, PSF.gaussian(0.006, GRID.pixscale / 2)))
    coef = jnp.asarray(np.random.default_rng(5).normal(size=BASIS.size))
    s = (0.0031, -0.0017)
    moved = spec.replace(basis=replace(BASIS, cx=BASIS.cx + s[0], cy=BASIS.cy + s[1]))
    a = frame_image(spec, coef, 0.006, -0.006, 0.005, source_shift=s)
    b = frame_image(moved, coef, 0.006, -0.006, 0.005)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12 * float(jnp.abs(b).max()))
    assert float(jnp.abs(a - frame_image(spec, coef, 0.006, -0.006, 0.005)).max()) > 0.01 * float(jnp.abs(b).max())


def test_bad_frames_prior_is_refused():
    with pytest.raises(InputError, match="registration prior sd"):
        FramesPrior(registration_sigma_pix=-1.0)
    with pytest.raises(InputError, match="registration prior sd"):
        FramesPrior(registration_sigma_pix="wide")
    with pytest.raises(InputError, match="symmetric"):
        FramesPrior(lens_cov=np.array([[1.0, 0.5], [0.0, 1.0]]))
    with pytest.raises(InputError, match="positive semi-definite"):
        FramesPrior(lens_cov=np.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(InputError, match=r"\(2F, 2F\)"):
        FramesPrior(lens_cov=np.eye(3))
    with pytest.raises(InputError, match=r"2 frames need a \(4, 4\)"):
        FramesPrior(lens_cov=np.eye(6)).lens_sqrt(_specs())
