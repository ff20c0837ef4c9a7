r"""Fast marginal likelihood through the telescope: the far-field series convolved once.

The model image of coefficient ``k`` is ``O[B_k(phi(theta))]``, with ``O`` the linear
instrument operator of :class:`~nsmass.model.instrument.Instrument` (sub-pixel samples of
the padded field -> PSF -> pixel response -> crop).  Split the sub-pixels into the near
disc (within ``r_near`` of the lens, exact at every theta_E) and the far field, where the
lensed basis is the same Taylor series in ``s = theta_E^2`` as in
:mod:`~nsmass.inference.expansion`::

    B_k(theta - s v) = sum_m s^m T_m,k(theta),
    T_m,k = (-1)^m sum_{a+b=m} vx^a vy^b / (a! b!)  d^a_x d^b_y B_k.

``O`` is linear, so the far part of every model column is ``sum_m s^m F_m,k`` with
``F_m = O[T_m]`` computed **once per PSF and lens position** (``M+1`` convolutions of the
basis), and the near part ``N_k(s) = O[exact B_k on the near disc]`` is non-zero only
within ``r_near`` + the PSF radius of the lens: a small window, convolved at every theta_E.
With ``W`` the weights::

    L^T W L = sum_{p+q<=M} s^(p+q) F_p W F_q^T  +  G(s) N(s)^T + N(s) G(s)^T + N(s) W N(s)^T,
    G(s) = sum_m s^m (F_m W)|window,        L^T W d = sum_m s^m F_m W d + N(s) W d.

The far-far series is truncated at total order ``M`` exactly as the unconvolved fast path;
with a delta-function PSF the two coincide.  An optional point source at the lens (its own
light) is one more, theta-independent column.
"""

from functools import lru_cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.core.lens import deflect
from ..model.core.shapelets import shapelet_basis, shapelet_factors
from .expansion import RANGE_RTOL, _order_pairs, near_count, near_radius
from .marginal import solve_normal

__all__ = ["PSFExpansionTerms", "NearWindow", "near_window", "near_response", "convolved_series", "convolved_parts",
           "psf_expansion_normal", "psf_expansion_marginal", "psf_expansion_bytes", "convolved_bytes"]


class PSFExpansionTerms(NamedTuple):
    """Precomputed pieces for one (data, weights, lens position, instrument); a pytree."""

    H: jax.Array  # (M+1, K, K) far-far normal-matrix series
    P: jax.Array  # (M+1, K) far projection series
    G: jax.Array  # (M+1, K, Nw) far columns times the weights on the window's image pixels
    dWd: jax.Array  # scalar
    w_win: jax.Array  # (Nw,) weights of the window's image pixels
    d_win: jax.Array  # (Nw,) data there
    pt_far: jax.Array  # (M+1, K) far columns . W . point source (zeros without lens light)
    pt_win: jax.Array  # (Nw,) the point source on the window's image pixels
    pWp: jax.Array  # scalar
    pWd: jax.Array  # scalar
    near_x: jax.Array  # (Nns,) arcsec: the exact near sub-pixels
    near_y: jax.Array
    R: jax.Array  # (Nns, Nw) response of the window's image pixels to each near sub-pixel
    theta_max: jax.Array  # scalar arcsec


class NearWindow(NamedTuple):
    """Static geometry of the exact near field (hashable: tuples and ints)."""

    sub_idx: tuple  # flat indices into the padded sub-grid of the near sub-pixels
    win_idx: tuple  # the same sub-pixels' flat indices in the window's sub-grid
    win_origin: tuple  # (row, col) of the window's first pixel in the padded pixel grid
    win_shape: tuple  # (rows, cols) in pixels
    out_win: tuple  # flat window-pixel indices that are image pixels
    out_img: tuple  # their flat indices in the (unpadded) image


def near_window(instrument, zx, zy, r_near):
    """Near sub-pixels (within ``r_near`` arcsec of the lens) and the pixel window that
    holds everything they reach through the PSF."""
    inst = instrument
    xs, ys = inst.sub_coordinates()
    r = np.hypot(xs - zx, ys - zy)
    near = r < r_near
    sub_idx = np.flatnonzero(near.ravel())
    s, ps = inst.supersample, inst.grid.pixscale
    p = inst.padded
    # window: pixels within r_near + PSF radius + 1 pixel of the lens, in the padded grid
    reach = r_near + (0.0 if inst.psf is None else inst.psf.radius) + 2 * ps
    xa, ya = p.axes()
    cols = np.flatnonzero(np.abs(xa - zx) <= reach)
    rows = np.flatnonzero(np.abs(ya - zy) <= reach)
    c0, c1, r0, r1 = cols[0], cols[-1] + 1, rows[0], rows[-1] + 1
    jj, ii = np.divmod(sub_idx, p.nx * s)  # sub-grid row, column
    if jj.size and (jj.min() < r0 * s or jj.max() >= r1 * s or ii.min() < c0 * s or ii.max() >= c1 * s):
        raise AssertionError("near disc outside its window")  # by construction; kept as a guard
    win_idx = (jj - r0 * s) * ((c1 - c0) * s) + (ii - c0 * s)
    # window pixels that are image pixels (the padding is not data)
    wr, wc = np.meshgrid(np.arange(r0, r1), np.arange(c0, c1), indexing="ij")
    q = inst.pad
    # only pixels the near disc can reach through the PSF kernel (a disc, not the rectangle)
    reach_disc = r_near + (0.0 if inst.psf is None else np.sqrt(2) * inst.psf.radius) + 1.5 * ps
    near_enough = np.hypot(xa[wc] - zx, ya[wr] - zy) <= reach_disc
    inside = (wr >= q) & (wr < q + inst.grid.ny) & (wc >= q) & (wc < q + inst.grid.nx) & near_enough
    out_win = np.flatnonzero(inside.ravel())
    out_img = ((wr - q) * inst.grid.nx + (wc - q)).ravel()[out_win]
    return NearWindow(tuple(int(i) for i in sub_idx), tuple(int(i) for i in win_idx), (int(r0), int(c0)),
                      (int(r1 - r0), int(c1 - c0)), tuple(int(i) for i in out_win), tuple(int(i) for i in out_img))


@lru_cache(maxsize=2)  # R is Nns x Nw doubles: hundreds of MB with a wide kernel; fits with and without lens light share it
def near_response(instrument, window):
    """``R`` (Nns, Nw), numpy: the image, on the window's image pixels, of unit sky
    brightness in each near sub-pixel -- through the PSF at its cell scale and the pixel
    response, exactly the instrument's operator (``'same'`` convolution, block means).

    With it the near field costs one matrix product per theta_E (``B^T R``) instead of K
    FFTs: on this machine 44 ms instead of ~200 ms at 484 shapelets."""
    inst = instrument
    s, m = inst.supersample, inst._m
    k = s // m  # PSF cells per detector pixel
    rows, cols = window.win_shape
    win_idx = np.asarray(window.win_idx, dtype=int)
    out_win = np.asarray(window.out_win, dtype=int)
    sj, si = np.divmod(win_idx, cols * s)  # window sub-pixel row, column
    cj, ci = sj // m, si // m  # their PSF cells
    if inst.psf is None:
        ker, c = np.ones((1, 1)), 0
    else:
        ker, c = inst.psf.kernel, inst.psf.half
    # A unit sub-pixel in cell (a, b) puts ker[y + c - a, x + c - b] / m^2 in image cell
    # (y, x) ('same' convolution); detector pixel (J, I) is the mean of its k x k cells, so
    # R = Kb[J k + c - a, I k + c - b] / (m k)^2 with Kb the kernel's k x k box sums at every
    # offset (zero beyond the kernel): one gather instead of a convolution per sub-pixel.
    pad = np.pad(ker, k - 1)
    nb0, nb1 = ker.shape[0] + k - 1, ker.shape[1] + k - 1
    Kb = sum(pad[u:u + nb0, v:v + nb1] for u in range(k) for v in range(k)) / (m * k) ** 2
    J, I = np.divmod(out_win, cols)
    pj, qi = J * k + c + (k - 1), I * k + c + (k - 1)  # Kb's index at a = b = 0
    R = np.empty((win_idx.size, out_win.size))
    for i0 in range(0, win_idx.size, 256):  # rows in blocks: the index arrays stay small
        P = pj[None, :] - cj[i0:i0 + 256, None]
        Q = qi[None, :] - ci[i0:i0 + 256, None]
        ok = (P >= 0) & (P < nb0) & (Q >= 0) & (Q < nb1)
        R[i0:i0 + 256] = np.where(ok, Kb[np.clip(P, 0, nb0 - 1), np.clip(Q, 0, nb1 - 1)], 0.0)
    return R


def psf_expansion_bytes(instrument, basis, order, n_window):
    """Peak bytes of a build: one order's sub-pixel Taylor term through the operator,
    the ``(M+1)`` convolved far columns, the series and the window blocks."""
    K, M1 = basis.size, order + 1
    per_order = K * instrument.n_sub * 8 * 3 + K * instrument.bytes_per_column()
    far = M1 * K * instrument.grid.npix * 8
    return per_order + 2 * far + M1 * K * K * 8 * 2 + M1 * K * n_window * 8


def convolved_bytes(instrument, basis, order, theta_max, eps_max):
    """Peak bytes of the convolved fast path for ``theta_max``: the build
    (:func:`psf_expansion_bytes`) plus the near response ``R`` (near sub-pixels x window
    pixels), the window bounded from the near disc."""
    n_near = near_count(instrument.padded, theta_max, basis, eps_max)
    nw = min(4 * n_near + instrument.grid.npix // 4, instrument.grid.npix)
    return psf_expansion_bytes(instrument, basis, order, nw) + 8 * n_near * instrument.supersample**2 * nw


def convolved_series(instrument, basis, zx, zy, *, order, theta_max, eps_max, lens_light=None):
    """``(window, terms_fn)`` for a lens at ``(zx, zy)`` and theta_E up to ``theta_max``:
    ``terms_fn(d, w) -> PSFExpansionTerms`` (one likelihood per image).  The convolved
    far-field terms ``F`` -- the PSF's FFTs, most of a build, independent of the data and
    the weights -- are computed once per geometry and shared by every image of it (and by
    the collapsed model's two projections)."""
    window, F, terms_fn = convolved_parts(instrument, basis, zx, zy, order=order, theta_max=theta_max,
                                          eps_max=eps_max, lens_light=lens_light)
    return window, lambda d, w: terms_fn(d, w, F)


def convolved_parts(instrument, basis, zx, zy, *, order, theta_max, eps_max, lens_light=None):
    """``(window, F, terms_fn)``: the convolved far-field terms ``F`` (computed once per
    geometry) and a jittable ``terms_fn(d, w, F) -> PSFExpansionTerms`` -- campaigns pass
    ``F`` to their compiled loop as an argument and assemble each realisation's normal
    series from it instead of redoing the PSF's FFTs.  The near window, its response and
    the lens's point image are prepared here, once."""
    r = near_radius(theta_max, basis.beta, basis.n_max, eps_max, pixscale=instrument.grid.pixscale)
    window = near_window(instrument, zx, zy, r)
    far, assemble = _builder(instrument, basis, int(order), window, lens_light)
    R = jnp.asarray(near_response(instrument, window))
    pt = (jnp.asarray(instrument.point_source(zx, zy)) if lens_light is not None
          else jnp.zeros(instrument.grid.shape))
    F = _far_terms(far, (instrument, basis, int(order), window, float(zx), float(zy)))
    return window, F, lambda d, w, F: assemble(F, d, w, zx, zy, float(theta_max), pt.astype(jnp.result_type(d)), R)


_FAR = {}  # the last geometry's F only: (order + 1) x K x N_pix doubles, 175 MB at the paper's size


def _far_terms(far, key):
    """F of the geometry ``key`` (instrument, basis, order, window, zx, zy): the same with
    or without the lens's light, so fits of one image with and without it share it."""
    if key not in _FAR:
        _FAR.clear()
        _FAR[key] = far(*key[-2:])
    return _FAR[key]


@lru_cache(maxsize=4)
def _builder(instrument, basis, order, win, lens_light):
    """Jitted ``far(zx, zy) -> F`` (the convolved far-field terms) and ``assemble(F, d, w, zx,
    zy, theta_max, pt, R) -> PSFExpansionTerms`` (the weighted normal series and
    projections) for one geometry."""
    inst = instrument
    xs, ys = inst.sub_coordinates()
    x1, y1 = xs[0], ys[:, 0]  # separable sub-grid axes (numpy: constants of the compiled build)
    H_sub, W_sub = inst.sub_shape
    far = np.ones(H_sub * W_sub, bool)
    far[np.asarray(win.sub_idx, dtype=int)] = False
    far = far.reshape(H_sub, W_sub)
    n1, n2 = basis.indices
    a_idx, b_idx, m_idx, coef = _order_pairs(order)
    out_img = np.asarray(win.out_img, dtype=int)
    near_sub = np.asarray(win.sub_idx, dtype=int)

    def far_terms(zx, zy):  # F_m = O[T_m] for m = 0..order: (M+1, K, Npix), data-independent
        fx, fy = shapelet_factors(x1 - basis.cx, y1 - basis.cy, basis.beta, basis.n_max, order)
        X, Y = jnp.meshgrid(x1, y1)
        dx, dy = X - zx, Y - zy
        r2 = jnp.where(far, dx * dx + dy * dy, 1.0)
        vx, vy = jnp.where(far, dx / r2, 0.0), jnp.where(far, dy / r2, 0.0)

        def order_m(mm):  # F_m = O[T_m]: (K, ny, nx)
            T = 0.0
            for a, b, m, c in zip(a_idx, b_idx, m_idx, coef):
                if m != mm:
                    continue
                V = c * vx**a * vy**b  # (H_sub, W_sub)
                T = T + fy[b][n2][:, :, None] * fx[a][n1][:, None, :] * V[None]
            return (-1.0) ** mm * inst.apply(jnp.where(far[None], T, 0.0))

        return jnp.stack([order_m(m).reshape(basis.size, -1) for m in range(order + 1)])

    def assemble(F, d, w, zx, zy, theta_max, pt, R):
        dflat, wflat = d.ravel(), w.ravel()
        Fw = F * wflat
        H = jnp.stack([sum(Fw[p] @ F[mm - p].T for p in range(mm + 1)) for mm in range(order + 1)])
        P = Fw @ dflat
        G = Fw[:, :, out_img]
        if lens_light is not None:
            pt = pt.ravel()
            pt_far, pt_win = Fw @ pt, pt[out_img]
            pWp, pWd = jnp.sum(wflat * pt * pt), jnp.sum(wflat * pt * dflat)
        else:
            pt_far, pt_win = jnp.zeros_like(P), jnp.zeros(out_img.size)
            pWp = pWd = jnp.zeros(())
        near_x, near_y = xs.ravel()[near_sub], ys.ravel()[near_sub]
        return PSFExpansionTerms(H, P, G, jnp.sum(wflat * dflat * dflat), wflat[out_img], dflat[out_img], pt_far,
                                 pt_win, pWp, pWd, jnp.asarray(near_x), jnp.asarray(near_y), R,
                                 jnp.asarray(theta_max, dflat.dtype))

    return jax.jit(far_terms), jax.jit(assemble)


def _near_image(terms, theta_e, zx, zy, basis):
    """``N`` (K, Nw): the exact lensed basis on the near sub-pixels through the instrument."""
    n1, n2 = basis.indices
    px, py, at_lens = deflect(terms.near_x, terms.near_y, zx, zy, theta_e * theta_e)
    B = shapelet_basis(px - basis.cx, py - basis.cy, basis.beta, n1, n2, basis.n_max)  # (Nns, K)
    B = jnp.where(at_lens[:, None], 0.0, B)
    return B.T @ terms.R


def psf_expansion_normal(terms, theta_e, zx, zy, *, basis, lens_light=None):
    """Normal equations ``(A, P)`` at ``theta_e`` through the telescope (jittable; no
    range check: see :func:`psf_expansion_marginal`); with ``lens_light="point"`` the
    last amplitude is the lens's flux."""
    s = theta_e * theta_e
    M = terms.H.shape[0] - 1
    pw = s ** jnp.arange(M + 1, dtype=terms.H.dtype)
    N = _near_image(terms, theta_e, zx, zy, basis)  # (K, Nw)
    G = jnp.tensordot(pw, terms.G, axes=1)
    Nw = N * terms.w_win
    # G N^T + N G^T + N W N^T = C + C^T with C = (G + N W / 2) N^T: one product, not three
    C = (G + 0.5 * Nw) @ N.T
    A = jnp.tensordot(pw, terms.H, axes=1) + C + C.T
    P = jnp.tensordot(pw, terms.P, axes=1) + Nw @ terms.d_win
    if lens_light is not None:
        b = jnp.tensordot(pw, terms.pt_far, axes=1) + Nw @ terms.pt_win
        A = jnp.block([[A, b[:, None]], [b[None, :], terms.pWp[None, None]]])
        P = jnp.concatenate([P, terms.pWd[None]])
    return A, P


def psf_expansion_marginal(terms, theta_e, zx, zy, *, basis, prior_precision=None, lens_light=None):
    """Marginal likelihood at ``theta_e`` (jittable, differentiable); NaN beyond
    ``terms.theta_max``.  With ``lens_light="point"`` the last amplitude is the lens's flux."""
    A, P = psf_expansion_normal(terms, theta_e, zx, zy, basis=basis, lens_light=lens_light)
    r = solve_normal(A, P, terms.dWd, prior_precision)
    ok = theta_e <= terms.theta_max * (1 + RANGE_RTOL)
    return r._replace(neg2lnl=jnp.where(ok, r.neg2lnl, jnp.nan), chi2=jnp.where(ok, r.chi2, jnp.nan))
