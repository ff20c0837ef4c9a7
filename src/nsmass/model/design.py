"""Lensed shapelet design matrix: ``L[i, k] = B_k(phi(theta_i; z, theta_E))``.

The lensed image of coefficients ``a`` is ``L @ a`` (surface brightness is conserved, so
the lensed galaxy is the unlensed one evaluated at the ray-traced position).  Pure JAX:
differentiable in ``theta_e``, ``zx``, ``zy`` and the basis centre.
"""

import jax
import jax.numpy as jnp
import numpy as np

from .core.lens import deflect
from .core.shapelets import shapelet_basis, shapelet_factors

__all__ = ["lensed_design", "lensed_columns", "telescope_design", "through_instrument", "through_bytes", "design_bytes", "DESIGN_CHUNK"]

# Design columns sent through the telescope at once.  All K at once, each call of the
# likelihood allocated ~1 GB of temporaries afresh (the sub-pixel columns, their FFTs): on a
# 41 x 41 image through the 30-m H PSF (279 x 279 cells, 496 shapelets) 0.70 s a call, 0.43 s
# of it the kernel's page faults; in blocks of 16 (a loop over blocks whose buffers are
# reused) 0.48 s, 0.05 s of it system time, the same numbers bit for bit.  (Blocks of 4 / 8 /
# 32 / 64: 0.47 / 0.48 / 0.57 / 0.56 s.)  Designs whose temporaries stay under
# DESIGN_BLOCK_BYTES go through at once (one program without a loop, as NUTS differentiates it).
DESIGN_CHUNK = 16
DESIGN_BLOCK_BYTES = 2**26


def lensed_design(x, y, basis, zx, zy, theta_e, source_shift=(0.0, 0.0)):
    """Design matrix at image-plane points ``x``, ``y`` (any shape S, arcsec).

    ``basis`` is a :class:`~nsmass.model.shapelets.ShapeletBasis`; returns ``S + (K,)``.
    A point exactly on the lens gets a zero row (its source point is at infinity).
    ``source_shift`` [arcsec, traceable] moves the galaxy from the basis centre.
    """
    px, py, at_lens = deflect(x, y, zx, zy, theta_e * theta_e)
    n1, n2 = basis.indices
    b = shapelet_basis(px - basis.cx - source_shift[0], py - basis.cy - source_shift[1], basis.beta, n1, n2,
                       basis.n_max)
    return jnp.where(at_lens[..., None], 0.0, b)


def telescope_design(grid, basis, zx, zy, theta_e, instrument=None, lens_light=None, source_shift=(0.0, 0.0)):
    """The model design through the telescope, ``(N_pix, K [+1])``, traceable in the lens
    position and theta_E: the lensed basis sampled on the instrument's padded sub-pixels
    and sent through its PSF and pixel response (pixel centres without one); with
    ``lens_light="point"`` a last column, the image of a unit-flux point at the lens.
    ``source_shift`` [arcsec]: the galaxy moved from the basis centre (a registration offset)."""
    if instrument is None:
        x, y = (jnp.asarray(v.ravel()) for v in grid.coordinates())
        L = lensed_design(x, y, basis, zx, zy, theta_e, source_shift)
    else:
        xs, ys = (jnp.asarray(v) for v in instrument.sub_coordinates())
        px, py, at_lens = deflect(xs, ys, zx, zy, theta_e * theta_e)
        L = through_instrument(instrument, lensed_columns(px - basis.cx - source_shift[0],
                                                          py - basis.cy - source_shift[1], at_lens, basis.beta,
                                                          *basis.indices, basis.n_max), basis.size)
    if lens_light is None:
        return L
    from .instrument import Instrument

    point = (instrument or Instrument(grid)).point_source(zx, zy).reshape(-1, 1)
    return jnp.concatenate([L, point.astype(L.dtype)], axis=1)


def lensed_columns(px, py, at_lens, beta, n1, n2, n_max):
    """``idx -> (len(idx), *px.shape)``: the shapelets ``(n1[idx], n2[idx])`` at source-plane
    points ``px``, ``py`` (relative to the basis centre), zero where ``at_lens`` -- the
    per-axis Hermite factors computed once, each column their product."""
    fx, fy = (f[0] for f in shapelet_factors(px, py, beta, n_max))
    fx = jnp.where(at_lens, 0.0, fx)  # (deflect's placeholder positions keep fy finite there)
    n1, n2 = jnp.asarray(n1), jnp.asarray(n2)
    return lambda idx: jnp.take(fx, n1[idx], axis=0) * jnp.take(fy, n2[idx], axis=0)


def through_instrument(instrument, columns, K, chunk=DESIGN_CHUNK, block_bytes=DESIGN_BLOCK_BYTES):
    """``(N_pix, K)``: each of the sky columns ``columns(idx) -> (len(idx), Ny s, Nx s)`` (on
    the instrument's padded sub-pixels) through its PSF and pixel response, ``chunk`` columns
    at a time (:data:`DESIGN_CHUNK`; all at once when their temporaries fit in
    ``block_bytes``, :data:`DESIGN_BLOCK_BYTES`)."""
    if not _in_blocks(instrument, K, chunk, block_bytes):
        return instrument.apply(columns(jnp.arange(K))).reshape(K, -1).T
    nb = -(-K // chunk)
    idx = jnp.asarray(np.minimum(np.arange(nb * chunk), K - 1).reshape(nb, chunk))  # (the last block padded)
    out = jax.lax.map(lambda ix: instrument.apply(columns(ix)).reshape(chunk, -1), idx)
    return out.reshape(nb * chunk, -1)[:K].T


def _in_blocks(instrument, K, chunk, block_bytes):
    """Whether :func:`through_instrument` sends ``K`` columns in blocks of ``chunk``."""
    return K > chunk and K * instrument.bytes_per_column() > block_bytes


def through_bytes(instrument, K, chunk=DESIGN_CHUNK, block_bytes=DESIGN_BLOCK_BYTES):
    """Bytes of the temporaries of :func:`through_instrument` for ``K`` columns."""
    return (chunk if _in_blocks(instrument, K, chunk, block_bytes) else int(K)) * instrument.bytes_per_column()


def design_bytes(npix, ncoef, itemsize=8, copies=3):
    """Memory estimate (bytes) of building and using an ``npix x ncoef`` design matrix:
    the matrix, its weighted copy and the autodiff/temporary copy."""
    return int(npix) * int(ncoef) * int(itemsize) * int(copies)
