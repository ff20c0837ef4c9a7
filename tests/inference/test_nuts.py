"""NUTS (full and collapsed) recovers a posterior known by quadrature.

Small problem: 9 shapelet coefficients, Gaussian noise, lens fixed, sky known.  With a
Gaussian likelihood the coefficients integrate out exactly, so the theta_E posterior is
``exp(-neg2lnl/2)`` on a grid (uniform prior) and each coefficient's posterior mean and
variance follow from the law of total variance over that grid:
``E[a] = sum p(t) a_hat(t)``, ``Var[a] = sum p(t) [C(t) + a_hat(t)^2] - E[a]^2``.
Tolerances: 4 Monte-Carlo standard errors (ArviZ MCSE of the mean / of the sd; tests/mcse.py).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsmass.errors import InputError
from nsmass.inference.diagnostics import summarize
from nsmass.inference.nuts import SamplerConfig, sample_posterior
from nsmass.inference.posterior import to_inference_data
from nsmass.model import PixelGrid, ShapeletBasis
from nsmass.model.bayes import LensModelSpec
from nsmass.model.design import lensed_design
from nsmass.model.priors import LensPrior, StrengthPrior
from mcse import check_moments

GRID = PixelGrid(17, 17, 0.004)
BASIS = ShapeletBasis(0.012, 2)
SIGMA_A = 2000.0
SKY = 400.0
THETA = 0.006


_XY = tuple(jnp.asarray(v.ravel()) for v in GRID.coordinates())
_design_j = jax.jit(lambda t: lensed_design(*_XY, BASIS, 1.5 * 0.004, -1.5 * 0.004, t))


def _design(theta):
    return np.asarray(_design_j(theta))


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(7)
    coef = np.array([300.0, 20.0, -40.0, 15.0, 30.0, -10.0, -60.0, 5.0, 25.0])
    mu = _design(THETA) @ coef
    var = np.maximum(mu + SKY, 1.0)
    counts = (mu + SKY + rng.normal(0, np.sqrt(var))).reshape(GRID.shape)
    spec = LensModelSpec(GRID, BASIS, SIGMA_A, LensPrior(1.5, -1.5), StrengthPrior("theta_e", 0.0, 0.02), sky=SKY,
                         likelihood="gaussian", variance=var.reshape(GRID.shape))
    # exact posterior by quadrature over theta_E
    thetas = np.linspace(1e-5, 0.02, 2001)
    d, w = counts.ravel() - SKY, 1.0 / var
    lnp, means, cvars = [], [], []
    for t in thetas:
        L = _design(t)
        A = L.T @ (L * w[:, None]) + np.eye(BASIS.size) / SIGMA_A**2
        P = L.T @ (w * d)
        C = np.linalg.inv(A)
        a_hat = C @ P
        _, logdet = np.linalg.slogdet(A)
        lnp.append(-0.5 * (np.sum(w * d * d) - P @ a_hat + logdet))
        means.append(a_hat)
        cvars.append(np.diag(C))
    lnp = np.array(lnp)
    p = np.exp(lnp - lnp.max())
    p /= p.sum()
    means, cvars = np.array(means), np.array(cvars)
    exact = {"theta_mean": p @ thetas, "theta_sd": np.sqrt(p @ thetas**2 - (p @ thetas) ** 2)}
    exact["coef_mean"] = p @ means
    exact["coef_sd"] = np.sqrt(p @ (cvars + means**2) - exact["coef_mean"] ** 2)
    assert exact["theta_sd"] < 0.1 * exact["theta_mean"]  # well inside the prior
    return spec, counts, var.reshape(GRID.shape), exact


CFG = SamplerConfig(chains=2, warmup=200, samples=450, seed=11, progress=False)  # checks scale with the MCSE


def test_full_nuts_recovers_theta_and_coefficients(problem):
    """Through chains in one vmapped program (the GPU's route); the default one-after-another
    route samples the full model in the tests below and in test_frames_nuts.py."""
    spec, counts, var, exact = problem
    res = sample_posterior(spec, counts, model="full", config=SamplerConfig(**{**CFG.to_dict(),
                                                                              "chain_method": "vectorized"}))
    assert res.mcmc.chain_method == "vectorized" and res.samples()["theta_e"].shape == (2, 450)
    s = res.samples()
    check_moments(s["theta_e"], exact["theta_mean"], exact["theta_sd"])
    for k in (0, 3, 8):
        check_moments(s["coef"][..., k], exact["coef_mean"][k], exact["coef_sd"][k])
    assert int(res.extra_fields()["diverging"].sum()) == 0
    idata = to_inference_data(res, ppc_draws=20)
    rows, warns = summarize(idata)
    assert rows["theta_e"]["r_hat"] < 1.01 and not warns


def test_collapsed_nuts_recovers_theta(problem):
    spec, counts, var, exact = problem
    res = sample_posterior(spec, counts, model="collapsed", config=CFG, variance=var)
    check_moments(res.samples()["theta_e"], exact["theta_mean"], exact["theta_sd"])
    # posterior predictive of the collapsed model draws coefficients from their conditional
    idata = to_inference_data(res, ppc_draws=40)
    mu = np.asarray(idata.posterior_predictive["model_image"]).reshape(-1, GRID.npix)
    m = _design(exact["theta_mean"]) @ exact["coef_mean"]
    resid = (mu.mean(0) - m) / np.sqrt(var.ravel())
    assert np.sqrt(np.mean(resid**2)) < 0.2  # mean predictive image within a fraction of the noise


def test_diagonal_mass_matrix_gives_the_same_answer(problem, monkeypatch):
    """... and takes no Hessian (issue 44: the MAP's dense autodiff Hessian through a PSF was the
    run's largest allocation, taken whatever the mass matrix): jax.hessian raises here."""
    def no_hessian(*a, **k):
        raise AssertionError("a Hessian was taken with --mass-matrix diagonal")

    monkeypatch.setattr(jax, "hessian", no_hessian)
    spec, counts, var, exact = problem
    res = sample_posterior(spec, counts, model="full",
                           config=SamplerConfig(chains=1, warmup=150, samples=250, seed=3, mass_matrix="diagonal",
                                                progress=False))
    check_moments(res.samples()["theta_e"], exact["theta_mean"], exact["theta_sd"])


@pytest.fixture(scope="module")
def psf_problem():
    """A Gaussian PSF (optical, at pixscale/2, sky on 2x2 sub-pixels) and the lens's light;
    the exact posterior by quadrature over theta_E with a dense numpy normal matrix (the
    coefficients and the flux are linear and Gaussian, so they integrate out exactly)."""
    from nsmass.inference.fit import _direct_design
    from nsmass.model.instrument import Instrument
    from nsmass.model.psf import PSF

    grid = PixelGrid(15, 15, 0.004)
    inst = Instrument(grid, PSF.gaussian(0.008, 0.002))
    design = _direct_design(grid, BASIS, 1.5 * 0.004, -1.5 * 0.004, inst, "point")  # (N, K + 1)
    sig_f = 5e4
    rng = np.random.default_rng(3)
    truth = np.array([300.0, 20.0, -40.0, 15.0, 30.0, -10.0, -60.0, 5.0, 25.0, 2.0e4])  # the last: lens photons
    mu = np.asarray(design(THETA)) @ truth
    var = np.maximum(mu + SKY, 1.0)
    counts = (mu + SKY + rng.normal(0, np.sqrt(var))).reshape(grid.shape)
    spec = LensModelSpec(grid, BASIS, SIGMA_A, LensPrior(1.5, -1.5), StrengthPrior("theta_e", 0.0, 0.02), sky=SKY,
                         likelihood="gaussian", variance=var.reshape(grid.shape), instrument=inst, lens_light="point",
                         lens_flux_sigma=sig_f)
    thetas = np.linspace(1e-5, 0.02, 801)
    d, w = counts.ravel() - SKY, 1.0 / var
    lam = np.r_[np.full(BASIS.size, 1 / SIGMA_A**2), 1 / sig_f**2]
    lnp, fm, fv = [], [], []
    for t in thetas:
        L = np.asarray(design(t))
        A = L.T @ (L * w[:, None]) + np.diag(lam)
        C = np.linalg.inv(A)
        a_hat = C @ (L.T @ (w * d))
        lnp.append(-0.5 * (np.sum(w * d * d) - (L.T @ (w * d)) @ a_hat + np.linalg.slogdet(A)[1]))
        fm.append(a_hat[-1])
        fv.append(C[-1, -1])
    lnp = np.array(lnp)
    p = np.exp(lnp - lnp.max())
    p /= p.sum()
    fm, fv = np.array(fm), np.array(fv)
    t_mean, f_mean = p @ thetas, p @ fm
    exact = {"theta_mean": t_mean, "theta_sd": np.sqrt(p @ thetas**2 - t_mean**2), "flux_mean": f_mean,
             "flux_sd": np.sqrt(p @ (fv + fm**2) - f_mean**2)}
    return spec, counts, var.reshape(grid.shape), exact


PSF_CFG = SamplerConfig(chains=2, warmup=120, samples=240, seed=5, progress=False)  # ~1 ms per gradient through the FFTs


def test_full_nuts_through_a_psf_with_lens_light_recovers_the_quadrature_posterior(psf_problem):
    spec, counts, var, exact = psf_problem
    s = sample_posterior(spec, counts, model="full", config=PSF_CFG).samples()
    check_moments(s["theta_e"], exact["theta_mean"], exact["theta_sd"])
    check_moments(s["lens_flux"], exact["flux_mean"], exact["flux_sd"])


def test_collapsed_nuts_through_a_psf_with_lens_light_recovers_theta(psf_problem):
    """The collapsed model through the PSF (the convolved fast series with the lens's light
    as one more marginalised amplitude, its prior the full model's): the same posterior,
    and its ``lens_flux`` draws (one from the exact conditional per draw) the quadrature's
    flux marginal."""
    spec, counts, var, exact = psf_problem
    res = sample_posterior(spec, counts, model="collapsed", config=PSF_CFG, variance=var)
    check_moments(res.samples()["theta_e"], exact["theta_mean"], exact["theta_sd"])
    idata = to_inference_data(res, ppc_draws=10)  # the predictive goes through the instrument too
    assert idata.posterior_predictive["model_image"].shape[-2:] == spec.grid.shape
    flux = idata.posterior["lens_flux"]
    assert flux.shape == res.samples()["theta_e"].shape
    check_moments(flux.values, exact["flux_mean"], exact["flux_sd"])


HYPER_BASIS = ShapeletBasis(0.012, 4, "triangular")  # 15 coefficients, orders 0..4
_hyper_design = jax.jit(lambda t: lensed_design(*_XY, HYPER_BASIS, 1.5 * 0.004, -1.5 * 0.004, t))


@pytest.fixture(scope="module")
def hyper_problem():
    """A galaxy drawn from the order law (amplitude 40, decay 1.2), Gaussian noise, lens
    fixed: with the hyperparameters sampled, the exact posterior of (theta_E, ln amplitude,
    decay) is the evidence ``Z`` times the uniform priors, integrated by quadrature on a
    41 x 61 x 61 grid, spacings <= 0.3 of each marginal's sd (the coefficients integrate out
    exactly at each point)."""
    from nsmass.model.source_prior import OrderHyperprior, OrderPrior

    law = OrderPrior(40.0, 1.2)
    rng = np.random.default_rng(12)
    coef = rng.normal(0.0, law.sigma(HYPER_BASIS))
    mu = np.asarray(_hyper_design(THETA)) @ coef
    var = np.maximum(mu + SKY, 1.0)
    counts = (mu + SKY + rng.normal(0, np.sqrt(var))).reshape(GRID.shape)
    hyper = OrderHyperprior.around(law)
    spec = LensModelSpec(GRID, HYPER_BASIS, law.sigma(HYPER_BASIS), LensPrior(1.5, -1.5),
                         StrengthPrior("theta_e", 0.0, 0.02), sky=SKY, likelihood="gaussian",
                         variance=var.reshape(GRID.shape), coef_hyperprior=hyper)
    d, w = counts.ravel() - SKY, 1.0 / var
    (alo, ahi), (dlo, dhi) = hyper.amplitude_bounds, hyper.decay_bounds
    us, decays = np.linspace(np.log(alo), np.log(ahi), 61), np.linspace(dlo, dhi, 61)
    log1n = OrderHyperprior.log1n(HYPER_BASIS)
    lam = np.exp(-2.0 * (us[:, None, None] - decays[None, :, None] * log1n))  # (61, 61, K)

    def neg2lnz(t):  # -2 ln Z over the (u, decay) grid at theta_E = t, up to a constant
        L = np.asarray(_hyper_design(t))
        A, P = L.T @ (L * w[:, None]), L.T @ (w * d)
        M = A + lam[..., :, None] * np.eye(HYPER_BASIS.size)
        a = np.linalg.solve(M, np.broadcast_to(P, lam.shape)[..., None])[..., 0]
        return np.sum(w * d * d) - np.einsum("...k,k->...", a, P) + np.linalg.slogdet(M)[1] - np.log(lam).sum(-1)

    from scipy.optimize import minimize_scalar

    coarse = np.linspace(0.002, 0.012, 41)
    i = int(np.argmin([neg2lnz(t).min() for t in coarse]))
    t0 = minimize_scalar(lambda t: neg2lnz(t).min(), bounds=(coarse[i - 1], coarse[i + 1]), method="bounded",
                         options={"xatol": 1e-9}).x
    h = 1e-3 * t0  # theta_E's width from the profile's curvature at its mode, then +-6 widths
    curv = (neg2lnz(t0 + h).min() - 2 * neg2lnz(t0).min() + neg2lnz(t0 - h).min()) / h**2
    thetas = np.linspace(t0 - 6 * np.sqrt(2 / curv), t0 + 6 * np.sqrt(2 / curv), 41)
    v = np.array([neg2lnz(t) for t in thetas])  # (41, 61, 61)
    p = np.exp(-0.5 * (v - v.min()))
    p /= p.sum()
    assert p[[0, -1]].sum() < 1e-6 * p.max() * p[0].size  # theta_E's grid holds the posterior
    mom = {}
    for name, axis, x in (("theta", (1, 2), thetas), ("u", (0, 2), us), ("decay", (0, 1), decays)):
        q = p.sum(axis=axis)
        m = q @ x
        mom[name] = (m, np.sqrt(q @ x**2 - m**2))
    return spec, counts, mom


HYPER_CFG = SamplerConfig(chains=1, warmup=150, samples=300, seed=11, progress=False)


def test_full_nuts_samples_the_source_hyperparameters_of_the_quadrature_posterior(hyper_problem):
    """``coef_hyperprior``: ``source_log_amplitude`` and ``source_decay`` sampled with the
    coefficients; their marginals and theta_E's are the quadrature's."""
    spec, counts, mom = hyper_problem
    res = sample_posterior(spec, counts, model="full", config=HYPER_CFG)
    s = res.samples()
    assert "adapted during warmup" in " ".join(res.notes)
    check_moments(s["theta_e"], *mom["theta"])
    check_moments(s["source_log_amplitude"], *mom["u"])
    check_moments(s["source_decay"], *mom["decay"])
    assert int(res.extra_fields()["diverging"].sum()) == 0


def test_chain_methods_fall_back_and_match_numpyros_route():
    """Parallel chains without the devices for them say so and run one after another (the
    vmapped route samples the model in test_full_nuts_recovers_theta_and_coefficients)."""
    from nsmass.inference.nuts import _chains_in_one_program, run_nuts

    # (a one-dimensional Gaussian potential: the fallback, not the model, is under test)
    few = SamplerConfig(chains=jax.local_device_count() + 1, warmup=5, samples=5, seed=8, progress=False,
                        chain_method="parallel")
    with pytest.warns(UserWarning, match="parallel chains need"):
        _, mcmc, *_ = run_nuts(lambda z: 0.5 * jnp.sum(z["x"] ** 2), lambda z: z, {"x": jnp.zeros(1)}, np.eye(1), few)
    assert mcmc.chain_method is _chains_in_one_program and mcmc.get_samples()["x"].shape == (few.chains * 5, 1)
    # sequential chains in one compiled program draw what numpyro's own chain-by-chain
    # route (taken with a progress bar) draws from the same keys
    seq = SamplerConfig(chains=2, warmup=20, samples=30, seed=4, progress=False)
    _, ours, *_ = run_nuts(lambda z: 0.5 * jnp.sum(z["x"] ** 2), lambda z: z, {"x": jnp.zeros(1)}, np.eye(1), seq)
    _, theirs, *_ = run_nuts(lambda z: 0.5 * jnp.sum(z["x"] ** 2), lambda z: z, {"x": jnp.zeros(1)}, np.eye(1),
                             SamplerConfig(**{**seq.to_dict(), "progress": True}))
    assert ours.chain_method is _chains_in_one_program and theirs.chain_method == "sequential"
    np.testing.assert_allclose(ours.get_samples(group_by_chain=True)["x"],
                               theirs.get_samples(group_by_chain=True)["x"], rtol=1e-12, atol=1e-15)
    with pytest.raises(InputError, match="chain method"):
        SamplerConfig(chain_method="threads")


def test_a_laplace_hessian_over_the_budget_is_refused_naming_diagonal(psf_problem, monkeypatch):
    """Through a PSF the Laplace mass matrix's Hessian holds a tangent per parameter, each with
    the K columns' passes through the telescope: with a budget between its estimate and the
    diagonal's, sample is refused before anything is built, naming --mass-matrix diagonal; the
    diagonal run's estimate fits."""
    from nsmass.errors import MemoryBudgetError
    from nsmass.inference.nuts import check_counts, sampler_bytes

    spec, counts, var, exact = psf_problem
    lap, diag = sampler_bytes(spec, "full"), sampler_bytes(spec, "full", "diagonal")
    inst = spec.instrument
    D = BASIS.size + 4 + (0 if spec.lens.fixed else 2) + 1  # (the coefficients, 4 non-linear sites, the lens, its flux)
    assert lap - diag >= (D - 1) * BASIS.size * inst.bytes_per_column()
    monkeypatch.setenv("NSMASS_MEMORY_BUDGET", str((lap + diag) // 2))
    with pytest.raises(MemoryBudgetError, match="use --mass-matrix diagonal"):
        check_counts(spec, counts, "full")
    check_counts(spec, counts, "full", mass_matrix="diagonal")
