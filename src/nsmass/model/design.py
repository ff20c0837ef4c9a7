"""Lensed shapelet design matrix: ``L[i, k] = B_k(phi(theta_i; z, theta_E))``.

The lensed image of coefficients ``a`` is ``L @ a`` (surface brightness is conserved, so
the lensed galaxy is the unlensed one evaluated at the ray-traced position).  Pure JAX:
differentiable in ``theta_e``, ``zx``, ``zy`` and the basis centre.
"""

import jax.numpy as jnp

from .core.lens import deflect
from .core.shapelets import shapelet_basis

__all__ = ["lensed_design", "telescope_design", "design_bytes"]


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
        xs, ys = (jnp.asarray(v.ravel()) for v in instrument.sub_coordinates())
        Ls = lensed_design(xs, ys, basis, zx, zy, theta_e, source_shift)
        L = instrument.apply(Ls.T.reshape((basis.size,) + instrument.sub_shape)).reshape(basis.size, -1).T
    if lens_light is None:
        return L
    from .instrument import Instrument

    point = (instrument or Instrument(grid)).point_source(zx, zy).reshape(-1, 1)
    return jnp.concatenate([L, point.astype(L.dtype)], axis=1)


def design_bytes(npix, ncoef, itemsize=8, copies=3):
    """Memory estimate (bytes) of building and using an ``npix x ncoef`` design matrix:
    the matrix, its weighted copy and the autodiff/temporary copy."""
    return int(npix) * int(ncoef) * int(itemsize) * int(copies)
