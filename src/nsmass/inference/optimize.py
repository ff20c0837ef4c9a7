"""One-dimensional minimisers of likelihood builds.

* :func:`minimise_parabolic`: the campaigns' jittable bounded minimiser -- a grid scan, then
  successive parabolic steps and a curvature stencil, one copy of the likelihood in its program;
* :func:`parabolic_search`: the same steps from Python on values that each cost a build (a
  single image's best fit, :meth:`~nsmass.inference.fit.ThetaFit.best_fit`, and the evidence's
  beta, :mod:`~nsmass.inference.source`), starting from points already had, the first few
  side by side."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .parallel import side_by_side

__all__ = ["minimise_parabolic", "parabolic_search", "OPTIMISER_CONSTANTS"]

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


# a lowest point whose neighbours lie this many times farther on one side than on the other
# takes its parabola through its two nearest points instead (parabolic_search)
LOPSIDED = 4.0


def _vertex_of(pts, a, b, c):
    """The vertex of the parabola through ``a, b, c`` (any order) and what it promises below
    ``f(b)``; not convex: the midpoint of the wider side of ``b`` among them, promising inf."""
    fa, fb, fc = pts[a], pts[b], pts[c]
    den = (b - a) * (fb - fc) - (b - c) * (fb - fa)
    curv = 2.0 * ((fa - fb) / (a - b) - (fc - fb) / (c - b)) / (a - c)  # the parabola's f''
    if not curv > 0:
        lo_, hi_ = min(a, b, c), max(a, b, c)
        return (0.5 * (lo_ + b) if b - lo_ > hi_ - b else 0.5 * (b + hi_)), np.inf
    x = b - 0.5 * ((b - a) ** 2 * (fb - fc) - (b - c) ** 2 * (fb - fa)) / den
    return x, 0.5 * curv * (x - b) ** 2


def parabolic_search(f, x0, lo, hi, *, step, xatol, ftol, known=None, workers=1, max_evals=24, first_round=True):
    """Minimise ``f`` on ``[lo, hi]`` from ``x0`` by successive parabolic interpolation:
    ``f`` at ``x0 -+ step`` (side by side with ``workers`` 2; ``known``: values already
    had, e.g. ``{x0: f(x0)}``), stepping outward by ``2 step`` while the lowest point is the
    last on its side, then the vertex of the parabola through the lowest point and its two
    neighbours until it lies within ``xatol`` of the lowest point and promises less than
    ``ftol`` below it, the last point having gained less than ``ftol`` (or a bound is
    reached).
    Where the lowest point's neighbour on one side lies more than :data:`LOPSIDED` times
    farther than on the other, the parabola goes through its two nearest points instead (a far
    neighbour made the steps creep in from the near side, 20 builds on a best fit's skewed
    theta_E curve); and the search ends when a last point within ``2 xatol`` did not gain
    and the next vertex promises less than ``ftol`` (the curve's rounding).
    ``first_round`` false: no first points, the steps start from ``known`` alone (points about the
    minimum already had).
    Returns ``{x: f(x)}`` of every point evaluated.  From a start near the minimum (an
    evidence ladder's next rung, a best fit's lowest grid point) it takes 3-5 evaluations where
    Brent's bounded search on a window of +-3 steps took 6-8, and ``known`` and the first pair
    cost one round."""
    pts = dict(known or {})
    first = [x for x in (x0, x0 - step, x0 + step) if lo <= x <= hi and x not in pts] if first_round else []
    for x, v in zip(first, side_by_side([partial(f, x) for x in first], workers)):
        pts[x] = v
    gained, last = np.inf, np.inf
    while len(pts) < max_evals:
        b = min(pts, key=pts.get)
        left, right = [x for x in pts if x < b], [x for x in pts if x > b]
        if not left or not right:  # the lowest point is an end: outward, to the parabola's vertex
            out = -1.0 if not left else 1.0  # (through it and its two neighbours) if that is convex
            near2 = sorted(left or right, key=lambda x: abs(x - b))[:2]
            x = b + out * 2 * step
            if len(near2) == 2:
                a, c = near2
                curv = 2.0 * ((pts[a] - pts[b]) / (a - b) - (pts[c] - pts[b]) / (c - b)) / (a - c)
                if curv > 0:
                    slope = (pts[a] - pts[b]) / (a - b) - 0.5 * curv * (a - b)  # f'(b) of the parabola
                    x = b + min(max(-slope / curv, -2 * step), 2 * step)
            x = min(max(x, lo), hi)
            if abs(x - b) < 0.5 * xatol or x in pts:
                break
            last = x
            pts[x] = f(x)
            gained = pts[b] - pts[x]
            continue
        a, c = max(left), min(right)
        x, gain = _vertex_of(pts, a, b, c)
        if max(b - a, c - b) > LOPSIDED * min(b - a, c - b):
            # one neighbour far: its parabola creeps towards the minimum from the near side
            # (linearly, 20 steps on a skewed theta_E curve); the one through the two points
            # nearest the lowest converges as the secant does, kept inside (a, c)
            p, q = sorted(sorted((x for x in pts if x != b), key=lambda x: abs(x - b))[:2])
            xn, gn = _vertex_of(pts, p, b, q)
            if np.isfinite(gn) and a < xn < c:
                x, gain = xn, gn
        # done when the vertex lies within xatol of the lowest point, promises less than ftol
        # and the last point gained less than ftol (an evidence sharp in beta -- a source in the
        # basis at high S/N, or 71 x 71 pixels -- needs beta finer than xatol, and a parabola
        # through points 0.05 apart can promise too little)
        # (or when the last point, within 2 xatol of the lowest, did not gain and the next
        # promises less than ftol: the curve's own rounding there, where parabolas are noise)
        if (abs(x - b) < xatol and gain < ftol and gained < ftol) or abs(x - b) < 1e-9 * max(1.0, abs(b)) \
                or x in pts or (gained <= 0 and abs(last - b) < 2 * xatol and gain < ftol):
            break
        last = x
        pts[x] = f(x)
        gained = pts[b] - pts[x]
    return pts
