"""Orthonormal 1-D Hermite functions (the Cartesian shapelet building block).

``phi_n(x) = (2^n n! sqrt(pi))^(-1/2) H_n(x) exp(-x^2/2)``, so that
``int phi_m phi_n dx = delta_mn`` (Refregier 2003, eq. 1).

They are evaluated with the stable normalised three-term recurrence

    phi_0 = pi^(-1/4) exp(-x^2/2)
    phi_1 = sqrt(2) x phi_0
    phi_{n+1} = sqrt(2/(n+1)) x phi_n - sqrt(n/(n+1)) phi_{n-1}

which never forms ``H_n`` or ``n!`` and so neither overflows nor loses precision: in
float64 it is accurate to ~1e-13 relative to the function's envelope up to n = 100 and
beyond (tested against mpmath).  Beyond ``|x| ~ 38`` ``exp(-x^2/2)`` underflows to 0,
which is the correct value to double precision for every order this package uses.
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["hermite_functions", "derivative_matrix", "hermite_function_derivatives"]


def hermite_functions(x, n_max):
    """phi_0 .. phi_{n_max} at ``x``; returns shape ``(n_max + 1,) + x.shape``.

    Differentiable with an analytic rule (``phi_n' = sqrt(n/2) phi_{n-1} -
    sqrt((n+1)/2) phi_{n+1}``) instead of autodiff through the recurrence loop: the
    sampler's gradient then costs about as much as one more forward pass.
    """
    n_max = int(n_max)
    if n_max < 0:
        raise ValueError(f"n_max must be >= 0, got {n_max}")
    return _hermite_jit(jnp.asarray(x), n_max)


# Jitted once per shape and order: called outside jit (simulators, tests, set-up code) the
# recurrence's ``lax.scan`` would otherwise be compiled anew at every call (its step is a
# fresh closure); inside a jitted caller this is inlined.
@partial(jax.jit, static_argnums=(1,))
def _hermite_jit(x, n_max):
    return _hermite(x, n_max)


@partial(jax.custom_jvp, nondiff_argnums=(1,))
def _hermite(x, n_max):
    return _hermite_recurrence(x, n_max)


@_hermite.defjvp
def _hermite_jvp(n_max, primals, tangents):
    (x,), (dx,) = primals, tangents
    phis = _hermite(x, n_max + 1)
    k = jnp.arange(n_max + 1, dtype=phis.dtype).reshape((-1,) + (1,) * x.ndim)
    lower = jnp.concatenate([jnp.zeros_like(phis[:1]), phis[: n_max]], axis=0)
    dphi = jnp.sqrt(k / 2.0) * lower - jnp.sqrt((k + 1.0) / 2.0) * phis[1 : n_max + 2]
    return phis[: n_max + 1], dphi * dx


def _hermite_recurrence(x, n_max):
    phi0 = jnp.pi ** (-0.25) * jnp.exp(-0.5 * x * x)
    if n_max == 0:
        return phi0[None]
    phi1 = jnp.sqrt(2.0) * x * phi0
    if n_max == 1:
        return jnp.stack([phi0, phi1])

    def step(carry, n):
        pm1, p = carry
        nf = n.astype(x.dtype)
        pn = jnp.sqrt(2.0 / (nf + 1.0)) * x * p - jnp.sqrt(nf / (nf + 1.0)) * pm1
        return (p, pn), pn

    _, rest = jax.lax.scan(step, (phi0, phi1), jnp.arange(1, n_max))
    return jnp.concatenate([phi0[None], phi1[None], rest], axis=0)


def derivative_matrix(n):
    """Matrix ``M`` with ``d/dx phi_k = sum_j M[k, j] phi_j`` for k, j < n (numpy).

    Uses ``phi_k' = sqrt(k/2) phi_{k-1} - sqrt((k+1)/2) phi_{k+1}``.  The last row
    needs ``phi_n`` which is outside the matrix, so callers evaluate ``a`` extra
    orders and discard the top ``a`` rows after ``a`` derivatives.
    """
    m = np.zeros((n, n))
    k = np.arange(n)
    m[k[1:], k[1:] - 1] = np.sqrt(k[1:] / 2.0)
    m[k[:-1], k[:-1] + 1] = -np.sqrt((k[:-1] + 1) / 2.0)
    return m


@partial(jax.jit, static_argnums=(1, 2))
def hermite_function_derivatives(x, n_max, order):
    """``d^a phi_n / dx^a`` for a = 0..order and n = 0..n_max.

    Returns shape ``(order + 1, n_max + 1) + x.shape``; exact (no finite differences):
    derivatives of Hermite functions are finite sums of Hermite functions.
    """
    order = int(order)
    n_ext = int(n_max) + order + 1
    phis = hermite_functions(x, n_ext - 1)
    m = jnp.asarray(derivative_matrix(n_ext), dtype=phis.dtype)
    out = [phis[: n_max + 1]]
    cur = phis
    for _ in range(order):
        cur = jnp.tensordot(m, cur, axes=1)
        out.append(cur[: n_max + 1])
    return jnp.stack(out)
