"""The lensed shapelet image for given coefficients, without building the design matrix.

Cartesian shapelets factorise, ``B_(n1 n2)(x, y) = fx[n1](x) fy[n2](y)``, so the lensed
model at image-plane pixels is ``sum_{n1 n2} A[n1, n2] fx[n1](phi_x) fy[n2](phi_y)`` with
``A`` the coefficients scattered into an ``(n_max+1)^2`` table (zeros outside a
triangular set).  That is ``N_pix (n_max+1)^2`` operations per image instead of the
``N_pix K`` design matrix plus its product, and the same in reverse mode: this is the
forward model the sampler differentiates.  Pure JAX, no numpyro.
"""

import jax.numpy as jnp

from .core.lens import deflect
from .core.shapelets import shapelet_factors

__all__ = ["coefficient_table", "lensed_image", "telescope_image"]


def coefficient_table(coef, basis):
    """Coefficients in ``basis`` order -> ``(n_max+1, n_max+1)`` table ``A[n1, n2]``."""
    n = basis.n_max + 1
    coef = jnp.asarray(coef)
    if basis.kind == "square":  # row-major (n1, n2): a plain reshape
        return coef.reshape(coef.shape[:-1] + (n, n))
    n1, n2 = basis.indices
    table = jnp.zeros(coef.shape[:-1] + (n, n), coef.dtype)
    return table.at[..., n1, n2].set(coef)


def lensed_image(x, y, basis, coef, zx, zy, theta_e, source_shift=(0.0, 0.0)):
    """Lensed surface brightness ``L(theta_E, z) @ coef`` at points ``x``, ``y`` (arcsec).

    Same result as ``lensed_design(x, y, basis, zx, zy, theta_e) @ coef`` (a point
    exactly on the lens gives 0), differentiable in every argument but ``basis``.
    ``source_shift`` [arcsec] moves the galaxy from the basis centre (traceable: a frame's
    registration offset).
    """
    px, py, at_lens = deflect(x, y, zx, zy, theta_e * theta_e)
    fx, fy = shapelet_factors(px - basis.cx - source_shift[0], py - basis.cy - source_shift[1], basis.beta,
                              basis.n_max)
    table = coefficient_table(coef, basis)
    img = jnp.einsum("n...,nm,m...->...", fx[0], table, fy[0])
    return jnp.where(at_lens, 0.0, img)


def telescope_image(grid, basis, coef, zx, zy, theta_e, instrument=None, flux=None, source_shift=(0.0, 0.0)):
    """The model image ``(ny, nx)`` [counts/pixel] of the coefficients through the telescope:
    the lensed galaxy on the instrument's padded sub-pixels, through its PSF and pixel
    response (pixel centres without one), plus ``flux`` times the image of a point at the
    lens -- ``telescope_design(...) @ [coef, flux]`` (:mod:`~nsmass.model.design`) with one
    pass through the operator instead of one per column."""
    if instrument is None:
        x, y = (jnp.asarray(v) for v in grid.coordinates())
        mu = lensed_image(x, y, basis, coef, zx, zy, theta_e, source_shift)
    else:  # sky on the instrument's padded sub-pixels -> PSF -> pixel response
        x, y = (jnp.asarray(v) for v in instrument.sub_coordinates())
        mu = instrument.apply(lensed_image(x, y, basis, coef, zx, zy, theta_e, source_shift))
    if flux is not None:
        from .instrument import Instrument

        mu = mu + flux * (instrument or Instrument(grid)).point_source(zx, zy)
    return mu
