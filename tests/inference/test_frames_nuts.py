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


def _check(x, mean, sd, n_mcse=4.0):
    import arviz as az

    mcse_mean = float(np.ravel(az.mcse(x, method="mean"))[0])
    ess = float(np.ravel(az.ess((x - x.mean()) ** 2, method="mean"))[0])
    mcse_sd = float(np.std((x - x.mean()) ** 2, ddof=1) / np.sqrt(ess) / (2 * x.std()))
    assert abs(x.mean() - mean) < n_mcse * mcse_mean, (x.mean(), mean, mcse_mean)
    assert abs(x.std(ddof=1) - sd) < n_mcse * mcse_sd, (x.std(ddof=1), sd, mcse_sd)


@pytest.mark.parametrize("model", ["collapsed", "full"])
def test_two_frame_nuts_is_the_joint_quadrature_posterior(problem, model):
    specs, frames, (mean, sd), single = problem
    res = sample_frames(specs, [c for c, _ in frames], model=model, config=CFG,
                        variances=[v for _, v in frames] if model == "collapsed" else None)
    t = res.samples()["theta_e"]
    _check(t, mean, sd)
    assert t.std() < 0.9 * min(s[1] for s in single)
    # the joint analytic curvature agrees with the posterior width (theta_E is near-Gaussian)
    assert res.joint_fit.sigma_laplace == pytest.approx(sd, rel=0.1)
    idata = frames_inference_data(res)
    assert idata.posterior["lens_x"].dims == ("chain", "draw", "frame")
    np.testing.assert_allclose(idata.posterior["lens_x"].values[0, 0], [1.5, -2.5])
    assert set(idata.observed_data.data_vars) == {"counts_1", "counts_2"}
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
