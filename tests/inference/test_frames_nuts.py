"""NUTS over two frames of one galaxy (issue 10, point 3): the joint posterior of theta_E
from the full and the collapsed model against quadrature of the joint marginal (numpy:
the two frames' normal matrices summed), narrower than either frame's alone.

The tiny problem of test_nuts.py (9 shapelets, Gaussian noise, sky known, lens fixed),
observed twice: the lens at (1.5, -1.5) pixels, then at (-2.5, 1.5) after it has moved.
Tolerances: 4 Monte-Carlo standard errors.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsmass.errors import InputError
from nsmass.inference.frames_nuts import frames_inference_data, sample_frames
from nsmass.inference.nuts import SamplerConfig
from nsmass.model import PixelGrid, ShapeletBasis
from nsmass.model.bayes import LensModelSpec
from nsmass.model.design import lensed_design
from nsmass.model.priors import LensPrior, SkyPrior, StrengthPrior
from mcse import check_moments

GRID = PixelGrid(17, 17, 0.004)
BASIS = ShapeletBasis(0.012, 2)
SIGMA_A = 2000.0
SKY = 400.0
THETA = 0.006
LENS = [(1.5, -1.5), (-2.5, 1.5)]
CFG = SamplerConfig(chains=2, warmup=150, samples=350, seed=5, progress=False)
_XY = tuple(jnp.asarray(v.ravel()) for v in GRID.coordinates())


_DESIGNS = {z: jax.jit(lambda t, z=z: lensed_design(*_XY, BASIS, z[0] * 0.004, z[1] * 0.004, t)) for z in LENS}


def _design(theta, z):
    return np.asarray(_DESIGNS[z](theta))


def _quadrature(frames, thetas):
    """Mean and sd of theta_E under a uniform prior: exp(-neg2lnl/2) on a grid, the
    coefficients integrated out with the summed normal matrices."""
    lnp = []
    for t in thetas:
        A, P, dWd = np.eye(BASIS.size) / SIGMA_A**2, 0.0, 0.0
        for (counts, var), z in frames:
            L = _design(t, z)
            w, d = 1.0 / var.ravel(), counts.ravel() - SKY
            A = A + L.T @ (L * w[:, None])
            P = P + L.T @ (w * d)
            dWd += np.sum(w * d * d)
        lnp.append(-0.5 * (dWd - P @ np.linalg.solve(A, P) + np.linalg.slogdet(A)[1]))
    p = np.exp(np.array(lnp) - max(lnp))
    p /= p.sum()
    m = p @ thetas
    return m, np.sqrt(p @ thetas**2 - m * m)


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(11)
    coef = np.array([300.0, 20.0, -40.0, 15.0, 30.0, -10.0, -60.0, 5.0, 25.0])
    frames, specs = [], []
    for z in LENS:
        mu = _design(THETA, z) @ coef
        var = np.maximum(mu + SKY, 1.0)
        counts = (mu + SKY + rng.normal(0, np.sqrt(var))).reshape(GRID.shape)
        frames.append((counts, var.reshape(GRID.shape)))
        specs.append(LensModelSpec(GRID, BASIS, SIGMA_A, LensPrior(*z), StrengthPrior("theta_e", 0.0, 0.02), sky=SKY,
                                   likelihood="gaussian", variance=var.reshape(GRID.shape)))
    # the posterior is narrow (sigma ~ 1e-5"): a fine grid over +- 12 single-frame sigma
    thetas = np.linspace(THETA - 1.2e-4, THETA + 1.2e-4, 801)
    joint = _quadrature(list(zip(frames, LENS)), thetas)
    single = [_quadrature([(f, z)], thetas) for f, z in zip(frames, LENS)]
    assert joint[1] < min(s[1] for s in single)  # the second epoch sharpens theta_E
    return specs, frames, joint, single


@pytest.mark.parametrize("model", ["collapsed", "full"])
def test_two_frame_nuts_is_the_joint_quadrature_posterior(problem, model):
    specs, frames, (mean, sd), single = problem
    res = sample_frames(specs, [c for c, _ in frames], model=model, config=CFG,
                        variances=[v for _, v in frames] if model == "collapsed" else None)
    t = res.samples()["theta_e"]
    check_moments(t, mean, sd)
    assert t.std() < 0.9 * min(s[1] for s in single)
    # the joint analytic curvature agrees with the posterior width (theta_E is near-Gaussian)
    assert res.joint_fit.sigma_laplace == pytest.approx(sd, rel=0.1)
    idata = frames_inference_data(res, ppc_draws=40)
    assert idata.posterior["lens_x"].dims == ("chain", "draw", "frame")
    np.testing.assert_allclose(idata.posterior["lens_x"].values[0, 0], [1.5, -2.5])
    assert set(idata.observed_data.data_vars) == {"counts_1", "counts_2"}
    # the posterior predictive of each frame: its mean model image is the true noise-free image
    # within the posterior's own spread (9 coefficients from 289 pixels: ~0.2 sigma rms), and
    # its replicated counts scatter about the model with the frame's variance
    coef = np.array([300.0, 20.0, -40.0, 15.0, 30.0, -10.0, -60.0, 5.0, 25.0])
    for k, ((counts, var), z) in enumerate(zip(frames, LENS), 1):
        mu = np.asarray(idata.posterior_predictive[f"model_image_{k}"]).reshape(-1, GRID.npix)
        rep = np.asarray(idata.posterior_predictive[f"counts_{k}"]).reshape(-1, GRID.npix)
        truth = _design(THETA, z) @ coef
        assert np.sqrt(np.mean(((mu.mean(0) - truth) / np.sqrt(var.ravel())) ** 2)) < 0.35
        assert np.mean((rep - mu - SKY) ** 2 / var.ravel()) == pytest.approx(1.0, abs=0.1)
    assert int(idata.sample_stats["diverging"].sum()) == 0


def test_bad_frame_specs_are_refused(problem):
    specs, frames, _, _ = problem
    counts = [c for c, _ in frames]
    other = specs[1].replace(basis=ShapeletBasis(0.015, 2))
    with pytest.raises(InputError, match="different shapelet basis"):
        sample_frames([specs[0], other], counts)
    with pytest.raises(InputError, match="sampled sky"):
        sample_frames([specs[0], specs[1].replace(sky=SkyPrior(SKY, 5.0))], counts)
    with pytest.raises(InputError, match="2 frames need 2 images"):
        sample_frames(specs, counts[:1])
    with pytest.raises(InputError, match="strength or distance"):
        sample_frames([specs[0], specs[1].replace(strength=StrengthPrior("theta_e", 0.0, 0.03))], counts)


# --- registration offsets: frame 2's galaxy is not where the registration puts it -----------
REG = (0.35, -0.25)  # pixels: the truth of frame 2's offset from frame 1
REG_SIGMA = 0.5  # pixels: its prior sd per axis


def _herm_design(theta, z, shift):
    """Plain-numpy lensed design (Hermite recurrence, the lens equation), the galaxy moved by
    ``shift`` [pixels; arrays of shape S give S + (N_pix, K)]: none of nsmass's design code."""
    ps = GRID.pixscale
    x, y = (v.ravel() for v in GRID.coordinates())
    sx, sy = (np.asarray(v, float)[..., None] for v in shift)
    dx, dy = x - z[0] * ps, y - z[1] * ps
    r2 = dx * dx + dy * dy
    u = (x - theta**2 * dx / r2 - sx * ps) / BASIS.beta
    v = (y - theta**2 * dy / r2 - sy * ps) / BASIS.beta

    def herm(t):
        h = [np.pi**-0.25 * np.exp(-0.5 * t * t), np.sqrt(2.0) * t * np.pi**-0.25 * np.exp(-0.5 * t * t)]
        for n in range(1, BASIS.n_max):
            h.append(np.sqrt(2.0 / (n + 1)) * t * h[n] - np.sqrt(n / (n + 1)) * h[n - 1])
        return np.stack(h[: BASIS.n_max + 1], axis=-1)

    n1, n2 = (np.asarray(i) for i in BASIS.indices)
    return herm(u)[..., n1] * herm(v)[..., n2] / BASIS.beta


def _reg_lnp(frames, theta, rx, ry):
    """ln posterior (up to a constant) at one theta_E and arrays of frame 2's offsets:
    the two frames' normal equations summed, the coefficients integrated out, the offsets'
    Gaussian prior."""
    rx, ry = np.asarray(rx, float), np.asarray(ry, float)
    (c1, v1), (c2, v2) = frames
    w1, d1, w2, d2 = 1.0 / v1.ravel(), c1.ravel() - SKY, 1.0 / v2.ravel(), c2.ravel() - SKY
    L1 = _herm_design(theta, LENS[0], (0.0, 0.0))
    L2 = _herm_design(theta, LENS[1], (rx, ry))
    A = (np.eye(BASIS.size) / SIGMA_A**2 + L1.T @ (L1 * w1[:, None])
         + np.einsum("...pk,p,...pl->...kl", L2, w2, L2))
    P = L1.T @ (w1 * d1) + np.einsum("...pk,p->...k", L2, w2 * d2)
    quad = np.einsum("...k,...k->...", P, np.linalg.solve(A, P[..., None])[..., 0])
    neg2 = np.sum(w1 * d1 * d1) + np.sum(w2 * d2 * d2) - quad + np.linalg.slogdet(A)[1]
    return -0.5 * (neg2 + (rx * rx + ry * ry) / REG_SIGMA**2)


@pytest.fixture(scope="module")
def registered():
    """Two frames of the tiny problem, frame 2's galaxy REG pixels off, and the 3-D
    quadrature (theta_E, reg_x, reg_y) of the joint marginal with the registration prior."""
    rng = np.random.default_rng(12)
    coef = np.array([300.0, 20.0, -40.0, 15.0, 30.0, -10.0, -60.0, 5.0, 25.0])
    frames, specs = [], []
    for k, z in enumerate(LENS):
        mu = _herm_design(THETA, z, REG if k else (0.0, 0.0)) @ coef
        var = np.maximum(mu + SKY, 1.0)
        frames.append(((mu + SKY + rng.normal(0, np.sqrt(var))).reshape(GRID.shape), var.reshape(GRID.shape)))
        specs.append(LensModelSpec(GRID, BASIS, SIGMA_A, LensPrior(*z), StrengthPrior("theta_e", 0.0, 0.02), sky=SKY,
                                   likelihood="gaussian", variance=var.reshape(GRID.shape)))

    # the offset is measured to ~0.002 px, theta_E to 1e-3: a box of > 6 sd around the mode
    from scipy.optimize import minimize

    mode = minimize(lambda q: -_reg_lnp(frames, THETA + 1e-5 * q[0], REG[0] + 1e-3 * q[1], REG[1] + 1e-3 * q[2]),
                    np.zeros(3), method="Nelder-Mead", options={"xatol": 1e-3, "fatol": 1e-6}).x
    t_ax = THETA + 1e-5 * mode[0] + np.linspace(-4.5e-5, 4.5e-5, 31)
    rx_ax = REG[0] + 1e-3 * mode[1] + np.linspace(-0.012, 0.012, 31)
    ry_ax = REG[1] + 1e-3 * mode[2] + np.linspace(-0.012, 0.012, 31)
    gx, gy = np.meshgrid(rx_ax, ry_ax, indexing="ij")
    lp = np.array([_reg_lnp(frames, t, gx, gy) for t in t_ax])
    p = np.exp(lp - lp.max())
    p /= p.sum()
    out = {}
    for name, ax, axes in (("theta_e", t_ax, (1, 2)), ("reg_x", rx_ax, (0, 2)), ("reg_y", ry_ax, (0, 1))):
        m = p.sum(axes)
        mean = m @ ax
        out[name] = (mean, np.sqrt(m @ ax**2 - mean**2))
        assert m[0] < 1e-4 * m.max() and m[-1] < 1e-4 * m.max()  # the box holds the posterior
    return specs, frames, out


def test_registration_offsets_nuts_is_the_3d_quadrature_posterior(registered):
    from nsmass.model.frames import FramesPrior

    specs, frames, want = registered
    prior = FramesPrior(registration_sigma_pix=REG_SIGMA)
    cfg = SamplerConfig(chains=2, warmup=150, samples=300, seed=6, progress=False)
    res = sample_frames(specs, [c for c, _ in frames], model="collapsed", config=cfg,
                        variances=[v for _, v in frames], prior=prior)
    s = res.samples()
    check_moments(s["theta_e"], *want["theta_e"])
    check_moments(s["reg_x"][..., 0], *want["reg_x"])
    check_moments(s["reg_y"][..., 0], *want["reg_y"])
    for i, name in enumerate(("reg_x", "reg_y")):  # and the truth is recovered
        assert abs(want[name][0] - REG[i]) < 4 * want[name][1]
    idata = frames_inference_data(res)
    assert idata.posterior["reg_x"].dims == ("chain", "draw", "frame_reg")
    assert '"registration_sigma_pix": 0.5' in idata.posterior.attrs["nsmass_frames_prior"]
    # ignoring the offset (the registered joint fit the sampler started from) moves theta_E
    # away from the truth by many sd
    assert abs(res.joint_fit.theta_e - THETA) > 10 * want["theta_e"][1]


def test_full_model_density_with_registration_is_the_gaussian_likelihood(registered):
    """The full model's log density at given coefficients, theta_E and offset equals the
    Gaussian log-likelihood of both frames (numpy design, galaxy of frame 2 moved) plus the
    priors: the registration offset enters the full model as it does the collapsed one."""
    from numpyro.infer.util import log_density

    from nsmass.model.frames import FramesPrior, frames_lens_model

    specs, frames, _ = registered
    prior = FramesPrior(registration_sigma_pix=REG_SIGMA)
    coef = np.array([290.0, 25.0, -35.0, 10.0, 33.0, -12.0, -55.0, 8.0, 20.0])
    vals = {"coef": jnp.asarray(coef), "theta_e": 0.0061, "reg_x_std": jnp.asarray([0.6]),
            "reg_y_std": jnp.asarray([-0.4])}
    got, _ = log_density(frames_lens_model, (specs,), {"data": [jnp.asarray(c) for c, _ in frames], "prior": prior},
                         vals)
    rx, ry = 0.6 * REG_SIGMA, -0.4 * REG_SIGMA
    ll = 0.0
    for k, ((counts, var), z) in enumerate(zip(frames, LENS)):
        mu = _herm_design(0.0061, z, (rx, ry) if k else (0.0, 0.0)) @ coef + SKY
        ll += -0.5 * np.sum((counts.ravel() - mu) ** 2 / var.ravel() + np.log(2 * np.pi * var.ravel()))
    lp = (-0.5 * np.sum(coef**2 / SIGMA_A**2 + np.log(2 * np.pi * SIGMA_A**2)) - np.log(0.02)
          - 0.5 * (0.6**2 + 0.4**2) - np.log(2 * np.pi))
    assert float(got) == pytest.approx(ll + lp, rel=1e-10)
