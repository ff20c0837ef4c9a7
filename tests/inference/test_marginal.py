"""Analytic marginal likelihood vs (a) a dense numpy computation of the Gaussian
integral, (b) brute-force numerical integration over the coefficients of a 2-coefficient
toy; gradients; conditioning errors; the fast expansion vs the direct path."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy import integrate

from nsmass.observation.exposure import ImageData
from nsmass.errors import IllConditionedError
from nsmass.inference.fit import LensLikelihood
from nsmass.inference.marginal import check_conditioning, data_constant, marginal_likelihood
from nsmass.model.shapelets import ShapeletBasis
from nsmass.model.simulate import SimulationConfig, simulate


def numpy_neg2lnl(L, d, w, lam=None):
    """-2 ln of int N(d; La, W^-1) N(a; 0, Lambda^-1) da (flat prior: drop its normalisation)
    written as the Gaussian it is: d ~ N(0, W^-1 + L Lambda^-1 L^T) for a proper prior."""
    N, K = L.shape
    if lam is not None:
        S = np.diag(1 / w) + L @ np.diag(1 / lam) @ L.T
        sign, logdet = np.linalg.slogdet(S)
        return d @ np.linalg.solve(S, d) + logdet + N * np.log(2 * np.pi)
    A = L.T @ (w[:, None] * L)
    P = L.T @ (w * d)
    return (w * d) @ d - P @ np.linalg.solve(A, P) + np.linalg.slogdet(A)[1]


@pytest.fixture
def toy():
    rng = np.random.default_rng(4)
    L = rng.normal(size=(40, 6))
    w = rng.uniform(0.5, 2.0, 40)
    d = L @ rng.normal(size=6) + rng.normal(size=40) / np.sqrt(w)
    return L, d, w


def test_matches_dense_numpy_flat_prior(toy):
    L, d, w = toy
    r = marginal_likelihood(jnp.asarray(L), jnp.asarray(d), jnp.asarray(w))
    assert float(r.neg2lnl) == pytest.approx(numpy_neg2lnl(L, d, w), rel=1e-12)
    a_hat = np.linalg.lstsq(np.sqrt(w)[:, None] * L, np.sqrt(w) * d, rcond=None)[0]
    np.testing.assert_allclose(np.asarray(r.coef), a_hat, rtol=1e-10)
    assert float(r.chi2) == pytest.approx(np.sum(w * (d - L @ a_hat) ** 2), rel=1e-10)


def test_matches_dense_numpy_gaussian_prior(toy):
    L, d, w = toy
    lam = np.full(6, 0.7)
    r = marginal_likelihood(jnp.asarray(L), jnp.asarray(d), jnp.asarray(w), prior_precision=lam)
    full = float(r.neg2lnl) + len(d) * np.log(2 * np.pi) + np.sum(np.log(1 / w))
    # data_constant adds exactly N ln 2pi + sum ln sigma^2
    assert full == pytest.approx(float(r.neg2lnl) + data_constant(1 / w), rel=1e-14)
    assert full == pytest.approx(numpy_neg2lnl(L, d, w, lam), rel=1e-12)


def test_brute_force_integration_two_coefficients():
    rng = np.random.default_rng(7)
    L = rng.normal(size=(12, 2))
    w = rng.uniform(1.0, 3.0, 12)
    d = L @ np.array([0.6, -0.3]) + rng.normal(size=12) / np.sqrt(w)
    lam = np.array([0.5, 2.0])
    const = data_constant(1 / w)

    def integrand(a2, a1, prior):
        a = np.array([a1, a2])
        chi2 = np.sum(w * (d - L @ a) ** 2)
        like = np.exp(-0.5 * chi2 - 0.5 * const)
        if prior:
            like *= np.exp(-0.5 * np.sum(lam * a * a)) * np.sqrt(np.prod(lam)) / (2 * np.pi)
        return like

    for prior in (False, True):
        val, err = integrate.dblquad(integrand, -4, 4, -4, 4, args=(prior,), epsabs=0, epsrel=1e-11)
        r = marginal_likelihood(jnp.asarray(L), jnp.asarray(d), jnp.asarray(w), lam if prior else None)
        ours = float(r.neg2lnl) + const - (0 if prior else 2 * np.log(2 * np.pi))
        assert -2 * np.log(val) == pytest.approx(ours, abs=1e-8)


def small_data(theta_e=0.005, seed=2, n=25, lens=(2.5, -1.5)):
    from nsmass.model.pixels import PixelGrid

    cfg = SimulationConfig(theta_e=theta_e, lens_pix=lens, grid=PixelGrid(n, n, 0.004), photons=2e6)
    return ImageData.from_observation(simulate(cfg, seed)), cfg


def test_check_grads_likelihood():
    data, _ = small_data()
    lk = LensLikelihood(data, ShapeletBasis(0.02, 5), (2.5, -1.5), method="direct")
    # the derivatives nsmass takes: first order both ways (NUTS: reverse; the collapsed model:
    # forward) and the curvature's forward-over-reverse (a user's Newton steps or Fisher errors)
    check_grads(lk.neg2lnl_fn, (0.005,), order=1, modes=["fwd", "rev"], eps=1e-7, rtol=1e-5)
    check_grads(jax.grad(lk.neg2lnl_fn), (0.005,), order=1, modes=["fwd"], eps=1e-7, rtol=1e-5)


def test_expansion_matches_direct_on_paper_setup():
    """The fast path's accuracy target: |Delta(-2 ln L)| <= 0.01 against the direct path."""
    obs = simulate(SimulationConfig(theta_e=0.01, lens_pix=(2.5, -2.5)), 5)
    data = ImageData.from_observation(obs)
    b = ShapeletBasis(0.03, 21)
    fast = LensLikelihood(data, b, (2.5, -2.5), method="fast", theta_e_max=0.015)
    direct = LensLikelihood(data, b, (2.5, -2.5), method="direct")
    ts = np.array([0.002, 0.006, 0.01, 0.015])
    f, cf = fast.scan(ts)
    g, cg = direct.scan(ts)
    np.testing.assert_allclose(f, g, rtol=0, atol=0.01)
    np.testing.assert_allclose(cf, cg, rtol=0, atol=0.01)


def test_ill_conditioned_basis_is_reported():
    data, _ = small_data(n=15)
    # beta = 0.1" with n_max = 12 on a 0.06" field: 169 functions far wider than the data,
    # numerically degenerate over it (the Cholesky factorisation fails)
    lk = LensLikelihood(data, ShapeletBasis(0.1, 12), (2.5, -1.5), method="direct")
    with pytest.raises(IllConditionedError, match="exceeds the field"):
        lk.evaluate(0.005)
    with pytest.raises(IllConditionedError, match="ill-conditioned"):
        check_conditioning(1e-14)
    with pytest.raises(IllConditionedError, match="not positive definite"):
        check_conditioning(np.nan)


def test_closed_form_derivative_of_the_marginal_equals_autodiff_of_the_cholesky():
    """marginal_neg2lnl's rule d(-2lnL) = d(d'Wd) - 2 a'dP + a'dA a + tr(C dA) against JAX
    differentiating solve_normal's Cholesky: value, forward and reverse gradients, second
    derivative; with and without a prior."""
    import jax
    import jax.numpy as jnp

    from nsmass.inference.marginal import marginal_neg2lnl, solve_normal

    rng = np.random.default_rng(0)
    K, N = 12, 60
    L0, L1 = jnp.asarray(rng.normal(size=(N, K))), jnp.asarray(rng.normal(size=(N, K)))
    d, w = jnp.asarray(rng.normal(size=N)), jnp.asarray(rng.uniform(0.5, 2.0, N))

    def parts(t):
        L = L0 + t * L1
        return L.T @ (L * w[:, None]), L.T @ (w * d * (1 + t)), jnp.sum(w * d * d) * (1 + t) ** 2

    for prior in (jnp.full(K, 0.1), None):
        ref = lambda t: solve_normal(*parts(t), prior).neg2lnl  # noqa: E731
        new = lambda t: marginal_neg2lnl(*parts(t), prior)[0]  # noqa: E731
        # each side one compiled program (op by op, the small derivatives cost ~10 s to dispatch)
        got = jax.jit(lambda t: (new(t), jax.jacfwd(new)(t), jax.grad(new)(t), jax.jacfwd(jax.jacfwd(new))(t)))(0.3)
        want = jax.jit(lambda t: (ref(t), jax.jacfwd(ref)(t), jax.grad(ref)(t), jax.hessian(ref)(t)))(0.3)
        for g, w_, rel in zip(got, want, (1e-13, 1e-10, 1e-10, 1e-8)):
            assert float(g) == pytest.approx(float(w_), rel=rel)
