"""2-D Cartesian shapelets (Refregier 2003): ``B_{n1,n2}(x, y; beta) =
beta^-1 phi_{n1}(x/beta) phi_{n2}(y/beta)``, orthonormal over the plane.

Coefficients are ordered by an explicit index table ``(n1, n2)`` (see
:mod:`nsmass.model.shapelets` for the square and triangular sets), so every kernel here
takes ``n1``/``n2`` integer arrays and never assumes a layout.
"""

from functools import partial

import jax
import jax.numpy as jnp

from .hermite import hermite_function_derivatives, hermite_functions

__all__ = ["shapelet_basis", "shapelet_factors"]


def shapelet_factors(x, y, beta, n_max, order=0):
    """Per-axis factors of the basis and its derivatives.

    Returns ``(fx, fy)`` of shape ``(order+1, n_max+1) + x.shape`` with
    ``fx[a, n] = d^a/dx^a [beta^-1/2 phi_n(x/beta)]`` (arcsec^-(a+1/2)), likewise ``fy``,
    so that ``d^a/dx^a d^b/dy^b B_{n1 n2} = fx[a, n1] * fy[b, n2]``.
    """
    ux, uy = x / beta, y / beta
    if order == 0:
        fx = hermite_functions(ux, n_max)[None]
        fy = hermite_functions(uy, n_max)[None]
    else:
        fx = hermite_function_derivatives(ux, n_max, order)
        fy = hermite_function_derivatives(uy, n_max, order)
    scale = beta ** (-0.5 - jnp.arange(order + 1, dtype=fx.dtype))
    shape = (order + 1,) + (1,) * (fx.ndim - 1)
    return fx * scale.reshape(shape), fy * scale.reshape(shape)


@partial(jax.jit, static_argnames=("n_max",))  # one program per shape when called outside jit
def shapelet_basis(x, y, beta, n1, n2, n_max):
    """Basis values ``B_k(x_i, y_i)`` for the index table (n1[k], n2[k]).

    ``x``, ``y``: any shape S (arcsec, relative to the shapelet centre).  Returns
    shape ``S + (K,)`` so that a flat pixel list gives the design matrix directly.
    """
    fx, fy = shapelet_factors(x, y, beta, n_max)
    fx = jnp.moveaxis(fx[0], 0, -1)
    fy = jnp.moveaxis(fy[0], 0, -1)
    return fx[..., n1] * fy[..., n2]
