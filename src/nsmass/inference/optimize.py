"""A jittable, vmappable bounded scalar minimiser: grid scan, then safeguarded Newton
steps with autodiff derivatives.  Used for theta_E best fits on both likelihood paths,
so speed comparisons between them compare likelihoods, not optimisers."""

import jax
import jax.numpy as jnp

__all__ = ["minimise_scalar"]


def minimise_scalar(f, lo, hi, n_grid=12, n_newton=4):
    """Minimise a smooth scalar ``f`` on ``[lo, hi]``.

    1. ``f`` on ``n_grid`` equally spaced points (``lax.map``: sequential, low memory);
    2. bracket = neighbours of the best grid point;
    3. ``n_newton`` Newton steps (exact ``f'``, ``f''`` by autodiff), each clipped to the
       bracket, which shrinks with the sign of ``f'`` (a bisection fallback where
       ``f'' <= 0``).

    Returns ``(t_best, f(t_best), f''(t_best))``.
    """
    ts = jnp.linspace(lo, hi, n_grid)
    vals = jax.lax.map(f, ts)
    vals = jnp.where(jnp.isfinite(vals), vals, jnp.inf)
    i = jnp.argmin(vals)
    a = ts[jnp.maximum(i - 1, 0)]
    b = ts[jnp.minimum(i + 1, n_grid - 1)]
    g = jax.grad(f)

    def gh(t):
        return jax.jvp(g, (t,), (jnp.ones_like(t),))

    def body(_, state):
        t, a, b = state
        gt, ht = gh(t)
        newton = t - gt / jnp.where(ht > 0, ht, 1.0)
        mid = jnp.where(gt > 0, 0.5 * (a + t), 0.5 * (t + b))
        tn = jnp.where((ht > 0) & (newton > a) & (newton < b), newton, mid)
        a = jnp.where(gt > 0, a, t)
        b = jnp.where(gt > 0, t, b)
        return tn, jnp.minimum(a, tn), jnp.maximum(b, tn)

    t, _, _ = jax.lax.fori_loop(0, n_newton, body, (ts[i], a, b))
    _, ht = gh(t)
    return t, f(t), ht
