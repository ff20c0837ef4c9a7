"""Poisson draws that stay Poisson at the counts of a sky-dominated pixel.

``jax.random.poisson`` (jax 0.10) casts the rate to float32 and evaluates the transformed-
rejection test of Hörmann (1993), ``log(v inv_alpha / (a / u_s^2 + b)) <= -lam + k log lam -
lgamma(k + 1)``, in float32.  The right-hand side is a difference of terms of order
``lam log lam``, so its float32 rounding distorts the distribution.  Measured with 4e6
draws per rate (``benchmarks/studies/poisson_draws.py``): at 85,000 counts the mean is 0.55
counts high (3.8 se), the variance 0.28 % high (3.9 se) and a 40-bin chi^2 against the exact
pmf is 682 for 39 dof; at 20,000 counts chi^2 = 93 (p ~ 2e-6); at 1e6 the variance is 2.6 %
high; at 8,700 (the paper's sky per pixel) and below no departure is seen.

Here the same algorithm (numpy's ``random_poisson_ptrs``) runs in the rate's dtype --
float64 under ``jax_enable_x64``, where that rounding is ~1e-10 at 85,000 counts and stays
below 1e-2 up to rates of ~1e12 -- and a pixel keeps its first accepted value.  Rates below
10 use Knuth's product of uniforms (no cancellation), also in the rate's dtype; nothing goes
through ``jax.random.poisson``.  Pure JAX: jit, vmap, CPU and GPU alike.
"""

import jax
import jax.numpy as jnp

SMALL_RATE = 10.0  # below: Knuth; at and above: transformed rejection (both in the rate's dtype)


def _ptrs(key, lam):
    """Transformed rejection with squeeze (Hörmann 1993, as numpy's ``random_poisson_ptrs``)
    for every element of ``lam`` (>= 10) at once; returns floats of ``lam``'s dtype."""
    log_lam = jnp.log(lam)
    b = 0.931 + 2.53 * jnp.sqrt(lam)
    a = -0.059 + 0.02483 * b
    inv_alpha = 1.1239 + 1.1328 / (b - 3.4)
    v_r = 0.9277 - 3.6224 / (b - 2.0)

    def body(carry):
        key, k_out, done = carry
        key, k_u, k_v = jax.random.split(key, 3)
        u = jax.random.uniform(k_u, lam.shape, lam.dtype) - 0.5
        v = jax.random.uniform(k_v, lam.shape, lam.dtype)
        us = 0.5 - jnp.abs(u)
        us_safe = jnp.where(us > 0, us, 1.0)  # u = -0.5 exactly: rejected below, no division by zero
        k = jnp.floor((2.0 * a / us_safe + b) * u + lam + 0.43)
        squeeze = (us >= 0.07) & (v <= v_r)
        reject = (k < 0) | (us < 0.013) & (v > us) | (us <= 0)
        log_ratio = jnp.log(v * inv_alpha / (a / (us_safe * us_safe) + b))
        accept = squeeze | (~reject & (log_ratio <= -lam + k * log_lam - jax.lax.lgamma(k + 1.0)))
        new = accept & ~done
        return key, jnp.where(new, k, k_out), done | accept

    init = (key, jnp.full(lam.shape, -1.0, lam.dtype), jnp.zeros(lam.shape, bool))
    return jax.lax.while_loop(lambda c: ~jnp.all(c[2]), body, init)[1]


def _knuth(key, lam):
    """Knuth's product of uniforms (in log form) for every element of ``lam`` (< 10) at once:
    count uniforms until their running log-product falls to ``-lam`` or below, minus one."""
    def body(carry):
        key, k, log_prod = carry
        key, k_u = jax.random.split(key)
        active = (k == 0) | (log_prod > -lam)
        log_u = jnp.log(jax.random.uniform(k_u, lam.shape, lam.dtype))
        return key, k + active, log_prod + jnp.where(active, log_u, 0.0)

    init = (key, jnp.zeros(lam.shape, lam.dtype), jnp.zeros(lam.shape, lam.dtype))
    return jax.lax.while_loop(lambda c: jnp.any((c[1] == 0) | (c[2] > -lam)), body, init)[1] - 1.0


def poisson(key, lam):
    """Poisson(``lam``) draws of ``lam``'s shape, as floats of its dtype (counts).

    ``lam`` must be finite and >= 0 (a rate of 0 gives 0); callers validate their images.
    Compiled once per shape and dtype (called op by op, its while loop would compile anew
    on every call)."""
    lam = jnp.asarray(lam)
    if not jnp.issubdtype(lam.dtype, jnp.floating):
        lam = lam.astype(float)
    return _poisson(key, lam)


@jax.jit
def _poisson(key, lam):
    small = lam < SMALL_RATE
    k_small, k_large = jax.random.split(key)
    knuth = _knuth(k_small, jnp.where(small, lam, 0.0))  # (placeholder rates where the other answers)
    large = _ptrs(k_large, jnp.where(small, 1e5, lam))
    return jnp.where(small, knuth, large)
