"""Lensed shapelet design matrix: ``L[i, k] = B_k(phi(theta_i; z, theta_E))``.

The lensed image of coefficients ``a`` is ``L @ a`` (surface brightness is conserved, so
the lensed galaxy is the unlensed one evaluated at the ray-traced position).  Pure JAX:
differentiable in ``theta_e``, ``zx``, ``zy`` and the basis centre.
"""

import jax.numpy as jnp

from .core.lens import deflect
from .core.shapelets import shapelet_basis

__all__ = ["lensed_design", "design_bytes"]


def lensed_design(x, y, basis, zx, zy, theta_e):
    """Design matrix at image-plane points ``x``, ``y`` (any shape S, arcsec).

    ``basis`` is a :class:`~nsmass.model.shapelets.ShapeletBasis`; returns ``S + (K,)``.
    A point exactly on the lens gets a zero row (its source point is at infinity).
    """
    px, py, at_lens = deflect(x, y, zx, zy, theta_e * theta_e)
    n1, n2 = basis.indices
    b = shapelet_basis(px - basis.cx, py - basis.cy, basis.beta, n1, n2, basis.n_max)
    return jnp.where(at_lens[..., None], 0.0, b)


def design_bytes(npix, ncoef, itemsize=8, copies=3):
    """Memory estimate (bytes) of building and using an ``npix x ncoef`` design matrix:
    the matrix, its weighted copy and the autodiff/temporary copy."""
    return int(npix) * int(ncoef) * int(itemsize) * int(copies)
