r"""The fast marginal likelihood for a lens whose position is a free parameter.

The far-field series of :mod:`~nsmass.inference.expansion` depends on the lens position
``z`` through the weight maps ``W vx^p vy^q`` (``v = (theta - z)/|theta - z|^2``), which are
not separable: rebuilding them for every ``z`` costs as much as the dense design.  But a
far pixel is at least ``R`` from the prior centre ``z0`` and the lens is held within
``delta_max < R`` of it, so every table is an analytic function of the offset
``delta = z - z0`` there, and a short Taylor series in ``delta`` is accurate::

    H_m(z0 + delta) = sum_{i + j <= Q} d^i_x d^j_y H_m(z0) delta_x^i delta_y^j / (i! j!),

its remainder ~ ``(delta_max / R)^(Q+1)`` of the z-dependent part.  The series are linear in
the weight maps ``W vx^p vy^q``, the only part that depends on ``z``, so the derivative
tables are the series of the maps' derivatives (nested forward-mode autodiff of a per-pixel
map at ``z0``, once per likelihood), in the compact ``(T, T)`` form over symmetric 1-D index
pairs; an evaluation combines them with
the monomials of ``theta_E^2`` and ``delta`` (one contraction) and adds the exact rows of
the pixels within ``R = r_near(theta_max) + delta_max`` of ``z0`` at the actual ``z``.  The
data enter linearly, so a sky level is ``P[counts] - sky P[1]`` as on the fixed-lens path.
No PSF yet: through a telescope the free lens takes the dense path.
"""

from functools import partial
from math import factorial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.core.lens import deflect
from ..model.core.shapelets import shapelet_basis
from .expansion import (_geometry, compact_index, lens_vectors, near_pixels, near_radius, normal_from_maps,
                        projection_from_maps, weight_powers)

__all__ = ["FreeLensTerms", "free_lens_terms", "free_lens_normal", "free_lens_bytes", "TAYLOR_ORDER"]

TAYLOR_ORDER = 4  # in the lens offset


def _alphas(Q):
    return [(i, k - i) for k in range(Q + 1) for i in range(k, -1, -1)]


class FreeLensTerms(NamedTuple):
    """Precomputed pieces for one image and one lens-prior centre; a pytree."""

    G: jax.Array  # (A, M+1, T, T): Taylor coefficients (multi-index a) of the compact far normal series
    P: jax.Array  # (A, M+1, K): ... of the far projection series of the counts
    P1: jax.Array  # (A, M+1, K): ... of a flat image (the sky)
    near_x: jax.Array  # (Nn,) arcsec
    near_y: jax.Array
    near_w: jax.Array
    near_n: jax.Array  # counts at the near pixels
    wsum: jax.Array  # sum w, sum w n, sum w n^2 over all pixels (d^T W d at any sky)
    wn: jax.Array
    wnn: jax.Array
    z0: jax.Array  # (2,) arcsec, the expansion centre
    delta_max: jax.Array  # arcsec
    theta_max: jax.Array  # arcsec


def free_lens_bytes(grid, basis, order, Q, n_near):
    """Peak bytes: the Taylor tables, the Taylor maps of the weights (with the nested
    tangents of the top order while they are built; 250 MB measured at the paper's size,
    246 MB estimated), one multi-index's contraction
    (:func:`~nsmass.inference.expansion.normal_from_maps`) at a time, and the near rows."""
    T = (basis.n_max + 1) * (basis.n_max + 2) // 2
    n_alpha = (Q + 1) * (Q + 2) // 2
    pairs = (order + 1) * (order + 2) // 2
    maps = (n_alpha + 4 * 2**Q) * pairs * grid.npix * 8  # measured: ~4 live nested tangents of the top order
    contract = pairs * (grid.nx * T + T * T) * 8
    return n_alpha * (order + 1) * (T * T + 2 * basis.size) * 8 + maps + contract + n_near * basis.size * 8 * 3


@partial(jax.jit, static_argnames=("grid", "basis", "order", "near_idx", "Q"))
def _taylor_tables(counts, w, zx0, zy0, *, grid, basis, order, near_idx, Q):
    """``(G, P, P1)``: the Taylor coefficients in the lens offset of the compact far normal
    series and of the projection series of the counts and of a flat image.  The series are
    linear in the weight maps ``W vx^p vy^q`` and only those depend on the lens position,
    so the Taylor coefficients of the series are the series of the maps' Taylor
    coefficients (nested forward-mode autodiff of a per-pixel map: cheap), contracted one
    multi-index at a time."""
    fx, fy, _, _, far = _geometry(zx0, zy0, grid, basis, order, near_idx)

    def powers(dz):
        vx, vy, _ = lens_vectors(zx0 + dz[0], zy0 + dz[1], grid, near_idx)
        return weight_powers(vx, vy, order)  # (pairs, ny, nx)

    z = jnp.zeros(2, counts.dtype)
    derivs, g = [powers(z)], powers
    for _ in range(Q):
        g = jax.jacfwd(g)
        derivs.append(g(z))
    maps = []
    for i, j in _alphas(Q):
        k = i + j
        part = derivs[k][(Ellipsis,) + (0,) * i + (1,) * j] if k else derivs[0]
        maps.append(part / (factorial(i) * factorial(j)))
    wf = jnp.where(far, w, 0.0)
    wd = wf * counts

    def one(V):
        return (normal_from_maps(wf[None] * V, fx, fy, basis, order),
                projection_from_maps(wd[None] * V, fx, fy, basis, order),
                projection_from_maps(wf[None] * V, fx, fy, basis, order))

    return jax.lax.map(one, jnp.stack(maps))


def free_lens_terms(counts, w, z0, *, grid, basis, order, theta_max, delta_max, Q=TAYLOR_ORDER, eps_max=0.7):
    """:class:`FreeLensTerms` of raw ``counts`` (masked pixels 0) with weights ``w`` for a lens
    within ``delta_max`` [arcsec] of ``z0`` (arcsec) and ``theta_E <= theta_max``."""
    zx0, zy0 = (float(v) for v in z0)
    r_near = near_radius(theta_max, basis.beta, basis.n_max, eps_max, pixscale=grid.pixscale)
    R = r_near + float(delta_max)
    near_idx = tuple(int(i) for i in near_pixels(grid, zx0, zy0, R))
    counts, w = jnp.asarray(counts), jnp.asarray(w)
    G, P, P1 = _taylor_tables(counts, w, zx0, zy0, grid=grid, basis=basis, order=order, near_idx=near_idx, Q=Q)
    xx, yy = grid.coordinates()
    sel = np.asarray(near_idx, dtype=int)
    cf, wf = counts.ravel(), w.ravel()
    return FreeLensTerms(G, P, P1, jnp.asarray(xx.ravel()[sel]),
                         jnp.asarray(yy.ravel()[sel]), wf[sel], cf[sel], jnp.sum(wf), jnp.sum(wf * cf),
                         jnp.sum(wf * cf * cf), jnp.asarray([zx0, zy0]), jnp.asarray(float(delta_max)),
                         jnp.asarray(float(theta_max)))


def free_lens_normal(terms, theta_e, zx, zy, sky, basis, Q=TAYLOR_ORDER):
    """``(A, P, d^T W d)`` at ``theta_E`` [arcsec], lens ``(zx, zy)`` [arcsec] and ``sky``
    [counts/pixel] (jittable, differentiable); ``d^T W d`` is NaN where the lens is beyond
    ``delta_max`` of the centre or ``theta_E`` beyond ``theta_max``."""
    s = theta_e * theta_e
    dx, dy = zx - terms.z0[0], zy - terms.z0[1]
    M1 = terms.G.shape[1]
    mono = jnp.stack([dx**i * dy**j for i, j in _alphas(Q)])  # (A,)
    wts = mono[:, None] * s ** jnp.arange(M1, dtype=terms.G.dtype)[None, :]  # (A, M+1)
    g1, g2 = compact_index(basis)
    A = jnp.tensordot(wts, terms.G, axes=2)[g1, g2]
    P = jnp.tensordot(wts, terms.P - sky * terms.P1, axes=2)
    px, py, at_lens = deflect(terms.near_x, terms.near_y, zx, zy, s)
    n1, n2 = basis.indices
    Ln = jnp.where(at_lens[:, None], 0.0, shapelet_basis(px - basis.cx, py - basis.cy, basis.beta, n1, n2, basis.n_max))
    Lw = Ln * terms.near_w[:, None]
    A = A + Ln.T @ Lw
    P = P + Lw.T @ (terms.near_n - sky)
    dWd = terms.wnn - 2.0 * sky * terms.wn + sky * sky * terms.wsum
    ok = (dx * dx + dy * dy <= terms.delta_max**2 * (1 + 1e-9)) & (theta_e <= terms.theta_max * (1 + 1e-9))
    return A, P, jnp.where(ok, dWd, jnp.nan)
