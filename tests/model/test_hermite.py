"""Hermite functions vs scipy (low order), mpmath (high order), and orthonormality by
Gauss-Hermite quadrature."""

import mpmath
import numpy as np
import pytest
from numpy.polynomial.hermite import hermgauss
from scipy.special import eval_hermite, factorial

from nsmass.model.core.hermite import derivative_matrix, hermite_function_derivatives, hermite_functions


def scipy_phi(n, x):
    return eval_hermite(n, x) * np.exp(-x * x / 2) / np.sqrt(2.0**n * factorial(n) * np.sqrt(np.pi))


def mp_phi(n, x):
    mpmath.mp.dps = 60
    x = mpmath.mpf(x)
    h = mpmath.hermite(n, x)
    return float(h * mpmath.exp(-x * x / 2) / mpmath.sqrt(mpmath.mpf(2) ** n * mpmath.factorial(n) * mpmath.sqrt(mpmath.pi)))


def test_low_order_matches_scipy():
    x = np.linspace(-8, 8, 161)
    phi = np.asarray(hermite_functions(x, 15))
    for n in range(16):
        np.testing.assert_allclose(phi[n], scipy_phi(n, x), rtol=0, atol=1e-13)


@pytest.mark.parametrize("n", [50, 80, 100, 120])
def test_high_order_matches_mpmath(n):
    # points spanning the oscillatory region and the tail of phi_n (turning point sqrt(2n+1))
    xs = np.array([0.0, 0.37, 1.9, 5.3, 9.1, np.sqrt(2 * n + 1) - 0.5, np.sqrt(2 * n + 1) + 1.5])
    phi = np.asarray(hermite_functions(xs, n))[n]
    ref = np.array([mp_phi(n, x) for x in xs])
    # relative to the envelope (~0.75 n^-1/12): absolute 1e-12 is ~1e-12 relative
    np.testing.assert_allclose(phi, ref, rtol=0, atol=1e-12)


def test_orthonormal_by_gauss_hermite_quadrature():
    # int phi_m phi_n dx = int H_m H_n e^{-x^2} c_m c_n dx: exact for a 140-point rule up to n = 100
    nodes, weights = hermgauss(140)
    phi = np.asarray(hermite_functions(nodes, 100))
    gram = (phi * (weights * np.exp(nodes**2))) @ phi.T
    np.testing.assert_allclose(gram, np.eye(101), atol=5e-12)


def test_derivatives_match_finite_differences_and_ladder():
    x = np.linspace(-5, 5, 41)
    d = np.asarray(hermite_function_derivatives(x, 10, 3))
    h = 1e-4
    fd1 = (np.asarray(hermite_functions(x + h, 10)) - np.asarray(hermite_functions(x - h, 10))) / (2 * h)
    np.testing.assert_allclose(d[1], fd1, atol=1e-7)
    # analytic: phi_0' = -x phi_0, phi_0'' = (x^2 - 1) phi_0
    phi0 = np.pi**-0.25 * np.exp(-x * x / 2)
    np.testing.assert_allclose(d[2, 0], (x * x - 1) * phi0, atol=1e-13)
    np.testing.assert_allclose(d[3, 0], (3 * x - x**3) * phi0, atol=1e-12)
    m = derivative_matrix(4)
    assert m[1, 0] == pytest.approx(np.sqrt(0.5)) and m[1, 2] == pytest.approx(-1.0)


def test_negative_order_rejected():
    with pytest.raises(ValueError, match="n_max"):
        hermite_functions(np.zeros(3), -1)


def test_autodiff_rule_matches_finite_differences_to_second_order():
    """The custom JVP (phi_n' from phi_{n-1}, phi_{n+1}) against central differences
    of the recurrence itself, first and second derivative, n up to 30."""
    import jax
    import jax.numpy as jnp

    from nsmass.model.core.hermite import hermite_functions

    x = jnp.linspace(-6.0, 6.0, 41)
    h = 1e-4
    f = lambda t: hermite_functions(t, 30)  # noqa: E731
    fj = jax.jit(f)  # jitted: one program per derivative, not one per primitive
    d1 = jax.jit(jax.vmap(jax.jacfwd(f)))(x)  # (41, 31)
    d1_rev = jax.jit(jax.vmap(jax.jacrev(f)))(x)
    fd1 = (fj(x + h) - fj(x - h)).T / (2 * h)
    np.testing.assert_allclose(d1, fd1, atol=1e-7)
    np.testing.assert_allclose(d1_rev, d1, atol=1e-13)
    d2 = jax.jit(jax.vmap(jax.jacfwd(jax.jacrev(f))))(x)
    fd2 = (fj(x + h) - 2 * fj(x) + fj(x - h)).T / h**2
    np.testing.assert_allclose(d2, fd2, atol=2e-5)
