r"""Fast marginal likelihood: exact near field + separable Taylor expansion far away.

Why it works
------------
Away from the lens the point-mass deflection is small,
``phi = theta - s v(theta)`` with ``s = theta_E^2`` and ``v = (theta - z)/|theta - z|^2``
fixed per pixel, so each lensed basis row is an entire function of ``s``::

    B_k(theta - s v) = sum_m (-s)^m / m!  (v . grad)^m B_k(theta)
                     = sum_{a,b} (-s)^(a+b) / (a! b!)  vx^a vy^b  d^a_x d^b_y B_k(theta).

Cartesian shapelets factorise, ``d^a_x d^b_y B_(n1 n2) = fx[a, n1](x) fy[b, n2](y)``,
and on a regular pixel grid every far-field contribution to ``L^T W L`` with weight map
``W vx^p vy^q`` factorises too.  Collecting powers of ``s``::

    (L^T W L)_far(s) = sum_m s^m H_m,
    H_m[(n1 n2),(m1 m2)] = (-1)^m sum_{p+q=m} sum_ij W_ij vx^p vy^q Ex_p[n1 m1](x_i) Ey_q[n2 m2](y_j),
    Ex_p[n m](x) = sum_{a+a'=p} fx[a, n](x) fx[a', m](x) / (a! a'!)

and likewise ``P_far(s) = sum_m s^m P_m``.  Each ``H_m`` costs one
``(n+1)^2 x nx x (n+1)^2`` product instead of ``N_pix x K^2``, and they are computed
once per weight map and lens position.  The pixels within ``r_near`` of the lens, where
the series would converge slowly, are kept exact (their rows are recomputed at every
``theta_E``).  The truncation order and ``r_near`` are chosen so that the expansion
parameter ``eps = theta_E,max^2 / r_near * sqrt(2 n_max + 1) / beta`` stays below
``eps_max``; the README and ``benchmarks/`` report |Delta(-2 ln L)| against the direct path.
"""

import math
from functools import partial
from math import factorial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.core.lens import deflect
from ..model.core.shapelets import shapelet_basis, shapelet_factors
from .marginal import solve_normal

DEFAULT_ORDER = 8  # far-field series order M of the fast path
DEFAULT_EPS = 0.7  # the series' radius of convergence used: |u| <= eps at the near disc's edge

__all__ = [
    "ExpansionTerms",
    "near_radius",
    "near_count",
    "DEFAULT_ORDER",
    "DEFAULT_EPS",
    "near_pixels",
    "normal_series",
    "projection_series",
    "assemble_terms",
    "expansion_terms",
    "expansion_normal",
    "expansion_marginal",
    "in_range",
    "FixedWeightTables",
    "fixed_weight_tables",
    "fixed_weight_neg2lnl",
]


class ExpansionTerms(NamedTuple):
    """Precomputed pieces for one (data, weights, lens position); a pytree."""

    H: jax.Array  # (M+1, K, K) far-field normal-matrix series
    P: jax.Array  # (M+1, K) far-field projection series
    dWd: jax.Array  # scalar, all pixels
    near_x: jax.Array  # (Nn,) arcsec, exact pixels
    near_y: jax.Array
    near_w: jax.Array  # (Nn,) weights of the exact pixels
    near_d: jax.Array  # (Nn,) data of the exact pixels
    theta_max: jax.Array  # scalar arcsec: the largest theta_E the near disc was built for

# beyond theta_max the series is not accurate (measured: +0.1 in -2lnL at 1.6x, NaN at
# 2.4x); expansion_marginal returns NaN there rather than a silently wrong number
RANGE_RTOL = 1e-9


def near_radius(theta_e_max, beta, n_max, eps_max=1.0, min_pix=1.5, pixscale=None):
    """Radius (arcsec) inside which rows are exact so the expansion parameter
    ``theta_E,max^2 / r * sqrt(2 n_max + 1)/beta <= eps_max``; at least ``min_pix`` pixels."""
    r = theta_e_max**2 * np.sqrt(2 * n_max + 1) / (beta * eps_max)
    if pixscale is not None:
        r = max(r, min_pix * pixscale)
    return float(r)


def near_pixels(grid, zx, zy, r_near):
    """Flat indices of pixels within ``r_near`` arcsec of the lens (numpy, static)."""
    xx, yy = grid.coordinates()
    r = np.hypot(xx - zx, yy - zy).ravel()
    return np.flatnonzero(r < r_near)


def _order_pairs(order):
    """Static index pairs ``(a, b)`` with ``a + b <= order``, their sums and the
    coefficients ``1 / (a! b!)`` (one vectorised product instead of a Python double loop:
    a small XLA program that compiles in a fraction of the time)."""
    a, b = np.array([(i, j) for i in range(order + 1) for j in range(order + 1 - i)]).T
    c = np.array([1.0 / (factorial(i) * factorial(j)) for i, j in zip(a, b)])
    return a, b, a + b, c


def _pair_factors(f, order, iu, ju):
    """E_p[t, i] = sum_{a+a'=p} f[a, iu[t], i] f[a', ju[t], i] / (a! a'!), p = 0..order,
    for the index pairs ``(iu, ju)``: shape ``(order+1, T, n_points)``."""
    a, b, m, c = _order_pairs(order)
    prod = f[a][:, iu, :] * f[b][:, ju, :] * jnp.asarray(c, f.dtype)[:, None, None]
    return jax.ops.segment_sum(prod, jnp.asarray(m), num_segments=order + 1, indices_are_sorted=False)


def _geometry(zx, zy, grid, basis, order, near_idx):
    xs, ys = grid.axes()
    fx, fy = shapelet_factors(jnp.asarray(xs) - basis.cx, jnp.asarray(ys) - basis.cy, basis.beta, basis.n_max, order)
    return (fx, fy) + lens_vectors(zx, zy, grid, near_idx)


def lens_vectors(zx, zy, grid, near_idx):
    """``(vx, vy, far)``: ``v = (theta - z)/|theta - z|^2`` on the far pixels (0 on the near
    ones, flat indices ``near_idx``) and the far mask, each ``(ny, nx)``: the only part of
    the far-field series that depends on the lens position."""
    xs, ys = grid.axes()
    X, Y = jnp.meshgrid(jnp.asarray(xs), jnp.asarray(ys))
    dx, dy = X - zx, Y - zy
    far = np.ones(grid.npix, bool)
    far[np.asarray(near_idx, dtype=int)] = False
    far = jnp.asarray(far.reshape(grid.shape))
    safe_r2 = jnp.where(far, dx * dx + dy * dy, 1.0)
    return dx / safe_r2, dy / safe_r2, far


def compact_index(basis):
    """``(g1, g2)``: where entry ``(k, l)`` of a (K, K) normal matrix sits in the compact
    ``(T, T)`` form over symmetric 1-D index pairs ``n <= m`` (:func:`normal_series_compact`)."""
    nm = basis.n_max
    iu, ju = np.triu_indices(nm + 1)
    pos = np.zeros((nm + 1, nm + 1), dtype=int)
    pos[iu, ju] = np.arange(iu.size)
    pos[ju, iu] = np.arange(iu.size)
    n1, n2 = basis.indices
    return pos[n1[:, None], n1[None, :]], pos[n2[:, None], n2[None, :]]


def normal_series(w, zx, zy, *, grid, basis, order, near_idx):
    """``H`` (M+1, K, K): far-field ``L^T W L`` as a power series in theta_E^2.
    Depends on the weights only, so a fixed variance map needs it once.

    ``Ex_p[n, m]`` is symmetric in (n, m), so only the ``n <= m`` pairs are contracted
    (a quarter of the products), then scattered back to the full (K, K) matrices.
    """
    g1, g2 = compact_index(basis)
    return normal_series_compact(w, zx, zy, grid=grid, basis=basis, order=order, near_idx=near_idx)[:, g1, g2]


def normal_series_compact(w, zx, zy, *, grid, basis, order, near_idx):
    """:func:`normal_series` before the scatter to (K, K): ``(M+1, T, T)`` over the
    symmetric 1-D index pairs (``T = (n+1)(n+2)/2``); index it with :func:`compact_index`."""
    fx, fy, vx, vy, far = _geometry(zx, zy, grid, basis, order, near_idx)
    return normal_from_maps(jnp.where(far, w, 0.0)[None] * weight_powers(vx, vy, order), fx, fy, basis, order)


def weight_powers(vx, vy, order):
    """``vx^p vy^q`` for every ``p + q <= order`` (the pairs of :func:`_order_pairs`):
    ``(pairs, ny, nx)``, the only lens-position dependence of the far-field series."""
    p, q, _, _ = _order_pairs(order)
    return vx[None] ** p[:, None, None] * vy[None] ** q[:, None, None]


def normal_from_maps(Wpq, fx, fy, basis, order):
    """The compact far-field normal series ``(M+1, T, T)`` from the weight maps
    ``Wpq = W vx^p vy^q`` (``(pairs, ny, nx)``, far pixels only): linear in them."""
    nm = basis.n_max
    iu, ju = np.triu_indices(nm + 1)
    Ex = _pair_factors(fx, order, iu, ju)  # (M+1, T, nx)
    Ey = _pair_factors(fy, order, iu, ju)  # (M+1, T, ny)
    p, q, m, _ = _order_pairs(order)
    # all (p, q) with p + q <= M at once: W vx^p vy^q contracted with Ex_p and Ey_q
    tmp = jnp.einsum("kyx,kuy->kxu", Wpq, Ey[q])  # (pairs, nx, T)
    G = jnp.einsum("ktx,kxu->ktu", Ex[p], tmp)  # (pairs, T, T)
    G = jax.ops.segment_sum(G, jnp.asarray(m), num_segments=order + 1)
    sign = jnp.asarray((-1.0) ** np.arange(order + 1), G.dtype)[:, None, None]
    return sign * G


def projection_series(d, w, zx, zy, *, grid, basis, order, near_idx):
    """``P`` (M+1, K): far-field ``L^T W d`` as a power series in theta_E^2."""
    fx, fy, vx, vy, far = _geometry(zx, zy, grid, basis, order, near_idx)
    return projection_from_maps(jnp.where(far, w * d, 0.0)[None] * weight_powers(vx, vy, order), fx, fy, basis, order)


def projection_from_maps(WDpq, fx, fy, basis, order):
    """The far-field projection series ``(M+1, K)`` from ``W d vx^p vy^q`` (``(pairs, ny,
    nx)``, far pixels only): linear in them."""
    n1, n2 = basis.indices
    p, q, m, c = _order_pairs(order)
    tmp = jnp.einsum("kji,kbj->kib", WDpq, fy[q])  # (pairs, nx, n+1)
    Pp = jnp.einsum("kai,kib->kab", fx[p], tmp) * jnp.asarray(c, WDpq.dtype)[:, None, None]
    Pm = jax.ops.segment_sum(Pp, jnp.asarray(m), num_segments=order + 1)
    sign = jnp.asarray((-1.0) ** np.arange(order + 1), Pm.dtype)[:, None]
    return sign * Pm[:, n1, n2]


def assemble_terms(H, d, w, zx, zy, *, grid, basis, order, near_idx, theta_max):
    """:class:`ExpansionTerms` from a precomputed ``H`` and this image's data.
    ``theta_max``: the theta_E the near disc ``near_idx`` was chosen for."""
    P = projection_series(d, w, zx, zy, grid=grid, basis=basis, order=order, near_idx=near_idx)
    idx = np.asarray(near_idx, dtype=int)
    xs, ys = grid.axes()
    X, Y = np.meshgrid(xs, ys)
    dflat, wflat = d.ravel(), w.ravel()
    return ExpansionTerms(
        H=H,
        P=P,
        dWd=jnp.sum(wflat * dflat * dflat),
        near_x=jnp.asarray(X.ravel()[idx]),
        near_y=jnp.asarray(Y.ravel()[idx]),
        near_w=wflat[idx],
        near_d=dflat[idx],
        theta_max=jnp.asarray(theta_max, dtype=dflat.dtype),
    )


@partial(jax.jit, static_argnames=("grid", "basis", "order", "near_idx"))
def _terms(d, w, zx, zy, theta_max, *, grid, basis, order, near_idx):
    kw = dict(grid=grid, basis=basis, order=order, near_idx=near_idx)
    return assemble_terms(normal_series(w, zx, zy, **kw), d, w, zx, zy, theta_max=theta_max, **kw)


def expansion_terms(d, w, zx, zy, *, grid, basis, order, near_idx, theta_max):
    """Precompute the far-field series for data ``d`` and weights ``w`` (both (ny, nx)).

    ``near_idx``: flat pixel indices kept exact (any int sequence), chosen with
    :func:`near_radius` for ``theta_max`` [arcsec], which the terms record.
    """
    return _terms(jnp.asarray(d), jnp.asarray(w), zx, zy, float(theta_max), grid=grid, basis=basis, order=order,
                  near_idx=tuple(int(i) for i in near_idx))


def in_range(terms, theta_e):
    """Whether ``theta_e`` is within the range the terms were built for (traceable)."""
    return theta_e <= terms.theta_max * (1 + RANGE_RTOL)


def expansion_normal(terms, theta_e, zx, zy, basis):
    """Normal equations ``(A, P) = (L^T W L, L^T W d)`` at ``theta_e`` from the far-field
    series and the exact near-field pixels (jittable; no range check: see
    :func:`expansion_marginal`)."""
    s = theta_e * theta_e
    M = terms.H.shape[0] - 1
    powers = s ** jnp.arange(M + 1, dtype=terms.H.dtype)
    A = jnp.tensordot(powers, terms.H, axes=1)
    P = jnp.tensordot(powers, terms.P, axes=1)
    px, py, at_lens = deflect(terms.near_x, terms.near_y, zx, zy, s)
    n1, n2 = basis.indices
    Ln = shapelet_basis(px - basis.cx, py - basis.cy, basis.beta, n1, n2, basis.n_max)
    Ln = jnp.where(at_lens[:, None], 0.0, Ln)
    Lw = Ln * terms.near_w[:, None]
    return A + Ln.T @ Lw, P + Lw.T @ terms.near_d


def expansion_marginal(terms, theta_e, zx, zy, basis, prior_precision=None):
    """Marginal likelihood at ``theta_e`` from precomputed terms (jittable, differentiable).

    Beyond ``terms.theta_max`` the series is not accurate: ``neg2lnl`` and ``chi2`` are
    NaN there (never a silently wrong value); rebuild the terms for a larger range."""
    A, P = expansion_normal(terms, theta_e, zx, zy, basis)
    r = solve_normal(A, P, terms.dWd, prior_precision)
    ok = in_range(terms, theta_e)
    return r._replace(neg2lnl=jnp.where(ok, r.neg2lnl, jnp.nan), chi2=jnp.where(ok, r.chi2, jnp.nan))


class FixedWeightTables(NamedTuple):
    """Factorisations of ``C^-1(theta_E)`` on a theta_E grid for a fixed weight map.

    With the weights fixed, ``C^-1 = L^T W L (+ Lambda)`` does not depend on the data, so
    one Cholesky factor per grid point serves every noise realisation; a realisation then
    costs two triangular solves per grid point.
    """

    thetas: jax.Array  # (J,)
    chol: jax.Array  # (J, K, K) Cholesky factors of the Jacobi-scaled C^-1
    scale: jax.Array  # (J, K) Jacobi scaling
    logdet: jax.Array  # (J,) ln det C^-1 (- ln det Lambda)
    near_proj: jax.Array  # (J, K, Nn) L_near^T W_near
    rcond: jax.Array  # (J,)


def fixed_weight_tables(H, near_x, near_y, near_w, thetas, zx, zy, basis, prior_precision=None):
    """Build :class:`FixedWeightTables` (jittable) from the far-field series ``H``."""
    n1, n2 = basis.indices

    def one(theta_e):
        s = theta_e * theta_e
        powers = s ** jnp.arange(H.shape[0], dtype=H.dtype)
        A = jnp.tensordot(powers, H, axes=1)
        px, py, at_lens = deflect(near_x, near_y, zx, zy, s)
        Ln = shapelet_basis(px - basis.cx, py - basis.cy, basis.beta, n1, n2, basis.n_max)
        Ln = jnp.where(at_lens[:, None], 0.0, Ln)
        Lw = Ln * near_w[:, None]
        A = A + Ln.T @ Lw
        prior_logdet = 0.0
        if prior_precision is not None:
            A = A + jnp.diag(prior_precision)
            prior_logdet = jnp.sum(jnp.log(prior_precision))
        diag = jnp.diagonal(A)
        sc = 1.0 / jnp.sqrt(jnp.where(diag > 0, diag, 1.0))
        chol = jnp.linalg.cholesky(A * sc[:, None] * sc[None, :])
        cd = jnp.diagonal(chol)
        rcond = jnp.where(jnp.all(diag > 0) & jnp.all(jnp.isfinite(cd)), (jnp.min(cd) / jnp.max(cd)) ** 2, jnp.nan)
        logdet = 2 * jnp.sum(jnp.log(cd)) - 2 * jnp.sum(jnp.log(sc)) - prior_logdet
        return chol, sc, logdet, Lw.T, rcond

    chol, sc, logdet, proj, rcond = jax.lax.map(one, thetas)
    return FixedWeightTables(thetas, chol, sc, logdet, proj, rcond)


def fixed_weight_neg2lnl(tables, P_series, dWd, near_d):
    """``-2 ln L`` on the table's theta_E grid for one image (flat prior or the table's)."""
    s = tables.thetas**2
    powers = s[:, None] ** jnp.arange(P_series.shape[0], dtype=P_series.dtype)[None, :]
    P = powers @ P_series + tables.near_proj @ near_d  # (J, K)
    Ps = P * tables.scale
    u = jax.scipy.linalg.solve_triangular(tables.chol, Ps[..., None], lower=True)[..., 0]
    return dWd - jnp.sum(u * u, axis=1) + tables.logdet


def near_count(grid, theta_e_max, basis, eps_max=DEFAULT_EPS):
    """Upper bound on the exact near-field pixels of the fast path for ``theta_e_max``
    (the disc of :func:`near_radius`, clipped to the grid)."""
    r = near_radius(theta_e_max, basis.beta, basis.n_max, eps_max, pixscale=grid.pixscale) / grid.pixscale
    return int(min(grid.npix, math.pi * (r + 1) ** 2))
