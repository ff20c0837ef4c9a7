"""A jittable, vmappable bounded scalar minimiser: grid scan, then safeguarded Newton
steps with autodiff derivatives.  Used for theta_E best fits on both likelihood paths,
so speed comparisons between them compare likelihoods, not optimisers."""

import jax
import jax.numpy as jnp

__all__ = ["minimise_scalar", "minimise_parabolic", "OPTIMISER_CONSTANTS"]

# constants that change the numbers a campaign produces (they enter its checkpoint digest)
OPTIMISER_CONSTANTS = {"curvature_step": 0.25, "min_step_frac": 1e-3, "tie_frac": 1e-4, "curvature_stencil": "inside"}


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
    vg = jax.value_and_grad(f)

    def fgh(t):  # f, f', f'' in one forward-over-reverse pass
        (ft, gt), (_, ht) = jax.jvp(vg, (t,), (jnp.ones_like(t),))
        return ft, gt, ht

    def body(_, state):
        # evaluates at t, then steps; one extra pass returns f and f'' at the final t, so the
        # derivative graph is traced (and compiled) once
        t, a, b, _, _, _ = state
        ft, gt, ht = fgh(t)
        newton = t - gt / jnp.where(ht > 0, ht, 1.0)
        mid = jnp.where(gt > 0, 0.5 * (a + t), 0.5 * (t + b))
        tn = jnp.where((ht > 0) & (newton > a) & (newton < b), newton, mid)
        a = jnp.where(gt > 0, a, t)
        b = jnp.where(gt > 0, t, b)
        return tn, jnp.minimum(a, tn), jnp.maximum(b, tn), t, ft, ht

    t0 = ts[i]
    nan = jnp.full_like(t0, jnp.nan)
    *_, t, ft, ht = jax.lax.fori_loop(0, n_newton + 1, body, (t0, a, b, nan, nan, nan))
    return t, ft, ht


def _vertex(a, b, c, fa, fb, fc):
    """Abscissa of the parabola's vertex through (a,fa), (b,fb), (c,fc)."""
    num = (b - a) ** 2 * (fb - fc) - (b - c) ** 2 * (fb - fa)
    den = (b - a) * (fb - fc) - (b - c) * (fb - fa)
    return b - 0.5 * num / jnp.where(den == 0, 1.0, den), den


def minimise_parabolic(f, lo, hi, n_grid=7, n_iter=4, curvature_step=0.25):
    """Derivative-free bounded minimiser for campaigns (fewer likelihood calls than
    Newton with autodiff second derivatives, which cost ~12 evaluations each here).

    Grid scan, then ``n_iter`` steps of successive parabolic interpolation inside the
    bracket around the best grid point; the curvature is a central second difference at
    ``t +- h`` with ``h = curvature_step x`` the curvature error estimated from the grid.
    Returns ``(t_best, f(t_best), f''(t_best))``.
    """
    ts = jnp.linspace(lo, hi, n_grid)
    vals = jax.lax.map(f, ts)
    vals = jnp.where(jnp.isfinite(vals), vals, jnp.inf)
    i = jnp.clip(jnp.argmin(vals), 1, n_grid - 2)
    a, b, c = ts[i - 1], ts[i], ts[i + 1]
    fa, fb, fc = vals[i - 1], vals[i], vals[i + 1]

    def body(_, st):
        a, b, c, fa, fb, fc = st
        x, den = _vertex(a, b, c, fa, fb, fc)
        width = c - a
        x = jnp.where((den == 0) | ~jnp.isfinite(x), 0.5 * (a + c), x)
        x = jnp.clip(x, a + 1e-3 * width, c - 1e-3 * width)
        x = jnp.where(jnp.abs(x - b) < 1e-4 * width, b + 1e-3 * width * jnp.sign(0.5 * (a + c) - b + 1e-30), x)
        fx = f(x)
        left = x < b
        better = fx < fb
        na = jnp.where(left, jnp.where(better, a, x), jnp.where(better, b, a))
        nb = jnp.where(better, x, b)
        nc = jnp.where(left, jnp.where(better, b, c), jnp.where(better, c, x))
        nfa = jnp.where(left, jnp.where(better, fa, fx), jnp.where(better, fb, fa))
        nfb = jnp.where(better, fx, fb)
        nfc = jnp.where(left, jnp.where(better, fb, fc), jnp.where(better, fc, fx))
        return na, nb, nc, nfa, nfb, nfc

    a, b, c, fa, fb, fc = jax.lax.fori_loop(0, n_iter, body, (a, b, c, fa, fb, fc))
    # curvature: grid second difference gives a scale, then a central difference at t
    j = jnp.clip(jnp.argmin(vals), 1, n_grid - 2)
    dt = ts[1] - ts[0]
    h_grid = (vals[j + 1] - 2 * vals[j] + vals[j - 1]) / dt**2
    sig = jnp.sqrt(2.0 / jnp.where(h_grid > 0, h_grid, 2.0 / dt**2))
    h = jnp.minimum(curvature_step * sig, 0.5 * dt)
    # the stencil stays inside [lo, hi] (a fast path is only valid up to hi): near an end it
    # is centred at the nearest admissible point, where the curvature is nearly the same
    c = jnp.clip(b, lo + h, hi - h)
    # the stencil in one lax.map: one copy of f in the program (compiled once), not three;
    # f(c) is skipped at run time when the stencil is centred on b (the usual case)
    pts, known = jnp.stack([c, c + h, c - h]), jnp.stack([c == b, False, False])
    fc0, fp, fm = jax.lax.map(lambda a: jax.lax.cond(a[1], lambda: fb, lambda: f(a[0])), (pts, known))
    return b, fb, (fp - 2 * fc0 + fm) / h**2
