"""A local source-plane grid: cubic B-splines on square nodes with a Matérn prior.

A shapelet basis centred on the galaxy resolves scales ``~ beta / sqrt(n_max)`` only
near its centre, and its order-law prior describes the galaxy as a whole.  Where the
lens falls on the galaxy's outskirts, real structure at the scale of the Einstein radius
is then outside what the source model can hold, and the fit turns it into "lensing".  A
:class:`NodeGrid` adds local freedom where theta_E is measured: a square patch of nodes
centred on the lens's source-plane position, each node the weight of a cubic B-spline
(C2-smooth, so the likelihood is smooth in theta_E and the lens position)::

    s(phi) = sum_k w_k b3((phi_x - x_k) / h) b3((phi_y - y_k) / h)

The weights have a Gaussian-process prior, ``w ~ N(0, sigma^2 R(ell))`` with the
Matérn-3/2 correlation of the node separations, ``R = (1 + sqrt3 d/ell) exp(-sqrt3 d/ell)``;
``sigma`` [counts per pixel, the image's unit] and ``ell`` [arcsec] are hyperparameters
chosen by the evidence (:mod:`nsmass.inference.local_source`), so the data decide how
much local structure the source has.  A GP restricted to a patch is the same GP's
marginal there, so the patch needs no boundary condition.  Pure JAX for the basis; the
prior is numpy (fixed numbers inside any jitted likelihood).
"""

import math
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from ..errors import InputError

__all__ = ["NodeGrid", "bspline3", "matern32"]


def bspline3(t):
    """The centred cubic B-spline ``b3(t)`` (support ``|t| < 2``, ``b3(0) = 2/3``, the
    integer translates sum to 1)."""
    a = jnp.abs(t)
    inner = 2.0 / 3.0 - a * a + 0.5 * a * a * a
    outer = (2.0 - a) ** 3 / 6.0
    return jnp.where(a < 1.0, inner, jnp.where(a < 2.0, outer, 0.0))


def matern32(d, ell):
    """Matérn-3/2 correlation of separations ``d`` for length ``ell`` (same unit)."""
    u = math.sqrt(3.0) * np.asarray(d, float) / float(ell)
    return (1.0 + u) * np.exp(-u)


@dataclass(frozen=True)
class NodeGrid:
    """``n x n`` nodes of spacing ``h`` [arcsec] centred on ``(cx, cy)`` [arcsec]."""

    cx: float
    cy: float
    h: float
    n: int

    def __post_init__(self):
        if not (np.isfinite(self.h) and self.h > 0):
            raise InputError(f"the source-grid spacing must be finite and > 0 arcsec, got {self.h!r}")
        if int(self.n) < 2:
            raise InputError(f"the source grid needs at least 2 x 2 nodes, got {self.n!r}")

    @classmethod
    def around(cls, cx, cy, radius, h):
        """Nodes covering the square of half-width ``radius`` [arcsec] about ``(cx, cy)``
        (one spline support beyond it on each side)."""
        if not (np.isfinite(radius) and radius > 0):
            raise InputError(f"the source-grid radius must be > 0 arcsec, got {radius!r}")
        n = 2 * int(math.ceil(radius / h)) + 3
        return cls(float(cx), float(cy), float(h), n)

    @property
    def size(self):
        return int(self.n) ** 2

    def axes(self):
        """Node coordinates along one axis, relative to the centre [arcsec]."""
        return (np.arange(self.n) - 0.5 * (self.n - 1)) * self.h

    def nodes(self):
        """``(x, y)`` of every node, each ``(K,)`` arcsec, x fastest."""
        a = self.axes()
        x, y = np.meshgrid(self.cx + a, self.cy + a)
        return x.ravel(), y.ravel()

    def evaluate(self, px, py):
        """Basis values at source-plane points ``px, py`` (any shape S): ``S + (K,)``."""
        a = jnp.asarray(self.axes())
        bx = bspline3((px[..., None] - self.cx - a) / self.h)  # S + (n,)
        by = bspline3((py[..., None] - self.cy - a) / self.h)
        return (by[..., :, None] * bx[..., None, :]).reshape(px.shape + (self.size,))

    def correlation(self, ell):
        """The Matérn-3/2 correlation matrix of the nodes for length ``ell`` [arcsec]."""
        x, y = self.nodes()
        d = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
        return matern32(d, ell)

    def to_dict(self):
        return {"centre": [self.cx, self.cy], "spacing": self.h, "nodes_per_axis": int(self.n),
                "basis": "cubic B-spline", "prior": "Matern-3/2, w ~ N(0, sigma^2 R(ell))"}
