"""The campaigns' jittable bounded scalar minimiser: a grid scan, then successive parabolic
steps and a curvature stencil, one copy of the likelihood in its program.  (A single
image's best fit, :meth:`~nsmass.inference.fit.ThetaFit.best_fit`, runs the same grid and
stencil rule from Python on the build's compiled likelihood, with Brent's method between.)"""

import jax
import jax.numpy as jnp

__all__ = ["minimise_parabolic", "OPTIMISER_CONSTANTS"]

# constants that change the numbers a campaign produces (they enter its checkpoint digest)
OPTIMISER_CONSTANTS = {"curvature_step": 0.25, "min_step_frac": 1e-3, "tie_frac": 1e-4, "curvature_stencil": "inside"}


def _vertex(a, b, c, fa, fb, fc):
    """Abscissa of the parabola's vertex through (a,fa), (b,fb), (c,fc)."""
    num = (b - a) ** 2 * (fb - fc) - (b - c) ** 2 * (fb - fa)
    den = (b - a) * (fb - fc) - (b - c) * (fb - fa)
    return b - 0.5 * num / jnp.where(den == 0, 1.0, den), den


def minimise_parabolic(f, lo, hi, n_grid=7, n_iter=4, curvature_step=0.25, has_aux=False):
    """Derivative-free bounded minimiser for campaigns (fewer likelihood calls than
    Newton with autodiff second derivatives, which cost ~12 evaluations each here).

    Grid scan, then ``n_iter`` steps of successive parabolic interpolation inside the
    bracket around the best grid point; the curvature is a central second difference at
    ``t +- h`` with ``h = curvature_step x`` the curvature error estimated from the grid.
    Returns ``(t_best, f(t_best), f''(t_best))``; with ``has_aux`` ``f`` returns ``(value,
    aux)`` and the result gains ``aux`` at ``t_best`` (from the evaluation that found it).

    Every evaluation -- grid, parabolic steps, curvature stencil -- is one pass of a single
    loop, so the compiled program holds one copy of ``f`` (a likelihood is most of a
    campaign's program: four copies took four times as long to compile).
    """
    g = f if has_aux else (lambda t: (f(t), jnp.zeros((), jnp.int32)))
    ts = jnp.linspace(lo, hi, n_grid)
    dt = ts[1] - ts[0]
    out = jax.eval_shape(g, ts[0])
    value_dtype = out[0].dtype
    aux0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), out[1])

    def sel(cond, x, y):
        return jax.tree.map(lambda u, v: jnp.where(cond, u, v), x, y)

    def curvature_step_of(vals):  # the stencil's half-width, from the grid's curvature
        j = jnp.clip(jnp.argmin(vals), 1, n_grid - 2)
        h_grid = (vals[j + 1] - 2 * vals[j] + vals[j - 1]) / dt**2
        sig = jnp.sqrt(2.0 / jnp.where(h_grid > 0, h_grid, 2.0 / dt**2))
        return jnp.minimum(curvature_step * sig, 0.5 * dt)

    def body(k, st):
        vals, auxs, tri, eb, sten = st
        # the bracket around the best grid point, once the grid is complete
        i = jnp.clip(jnp.argmin(vals), 1, n_grid - 2)
        init = (ts[i - 1], ts[i], ts[i + 1], vals[i - 1], vals[i], vals[i + 1])
        tri = sel(k == n_grid, init, tri)
        eb = sel(k == n_grid, jax.tree.map(lambda v: v[i], auxs), eb)
        a, b, c, fa, fb, fc = tri
        # this pass's point: a grid point, a parabolic step, or a stencil point
        x, den = _vertex(a, b, c, fa, fb, fc)
        width = c - a
        x = jnp.where((den == 0) | ~jnp.isfinite(x), 0.5 * (a + c), x)
        x = jnp.clip(x, a + 1e-3 * width, c - 1e-3 * width)
        x = jnp.where(jnp.abs(x - b) < 1e-4 * width, b + 1e-3 * width * jnp.sign(0.5 * (a + c) - b + 1e-30), x)
        # the stencil stays inside [lo, hi] (a fast path is only valid up to hi): near an end
        # it is centred at the nearest admissible point, where the curvature is nearly the same
        h = curvature_step_of(vals)
        cc = jnp.clip(b, lo + h, hi - h)
        s = k - n_grid - n_iter
        x = jnp.where(k < n_grid, ts[jnp.minimum(k, n_grid - 1)],
                      jnp.where(s < 0, x, cc + jnp.where(s == 1, h, jnp.where(s == 2, -h, 0.0))))
        # f(cc) is skipped when the stencil is centred on b (the usual case)
        fx, ex = jax.lax.cond((s == 0) & (cc == b), lambda _: (fb.astype(value_dtype), eb), g, x)
        # grid pass
        grid_pass = k < n_grid
        kk = jnp.minimum(k, n_grid - 1)
        vals = jnp.where(grid_pass, vals.at[kk].set(jnp.where(jnp.isfinite(fx), fx, jnp.inf)), vals)
        auxs = sel(grid_pass, jax.tree.map(lambda v, e: v.at[kk].set(e), auxs, ex), auxs)
        # parabolic pass
        left = x < b
        better = fx < fb
        new = (jnp.where(left, jnp.where(better, a, x), jnp.where(better, b, a)),
               jnp.where(better, x, b),
               jnp.where(left, jnp.where(better, b, c), jnp.where(better, c, x)),
               jnp.where(left, jnp.where(better, fa, fx), jnp.where(better, fb, fa)),
               jnp.where(better, fx, fb),
               jnp.where(left, jnp.where(better, fb, fc), jnp.where(better, fc, fx)))
        par = (k >= n_grid) & (s < 0)
        tri = sel(par, new, tri)
        eb = sel(par & better, ex, eb)
        # stencil pass
        sten = jnp.where((s >= 0) & (jnp.arange(3) == s), fx, sten)
        return vals, auxs, tri, eb, sten

    inf = jnp.full((), jnp.inf, value_dtype)
    st0 = (jnp.full((n_grid,), jnp.inf, value_dtype),
           jax.tree.map(lambda z: jnp.zeros((n_grid,) + z.shape, z.dtype), aux0),
           (ts[0], ts[0], ts[0], inf, inf, inf), aux0, jnp.zeros(3, value_dtype))
    vals, _, (_, b, _, _, fb, _), eb, (fc0, fp, fm) = jax.lax.fori_loop(0, n_grid + n_iter + 3, body, st0)
    h = curvature_step_of(vals)
    result = (b, fb, (fp - 2 * fc0 + fm) / h**2)
    return result + (eb,) if has_aux else result
