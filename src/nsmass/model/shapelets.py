"""Shapelet index sets and the (unlensed) shapelet model of a source.

* ``square``: n1, n2 <= n_max each -- the paper's set, (n_max+1)^2 functions
  (22 x 22 = 484 for n_max = 21).
* ``triangular``: n1 + n2 <= n_max -- (n_max+1)(n_max+2)/2 functions (253 for 21), the
  set lenstronomy's ``SHAPELETS`` uses.

Coefficients are ordered row-major in (n1, n2) for ``square`` and by total order then n1
for ``triangular``; :func:`basis_indices` is the single source of that order.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

from .core.shapelets import shapelet_basis

__all__ = ["ShapeletBasis", "basis_indices", "n_coefficients", "PAPER_NMAX"]

PAPER_NMAX = 21  # the paper's maximum shapelet order per axis (its square basis): --source shapelets' default

BASIS_KINDS = ("square", "triangular")


def basis_indices(n_max, kind="square"):
    """``(n1, n2)`` integer arrays of the basis functions, in coefficient order."""
    n_max = int(n_max)
    if n_max < 0:
        raise ValueError(f"n_max must be >= 0, got {n_max}")
    if kind == "square":
        n1, n2 = np.meshgrid(np.arange(n_max + 1), np.arange(n_max + 1), indexing="ij")
        return n1.ravel(), n2.ravel()
    if kind == "triangular":
        pairs = [(n - j, j) for n in range(n_max + 1) for j in range(n + 1)]
        a = np.array(pairs, dtype=int)
        return a[:, 0], a[:, 1]
    raise ValueError(f"basis kind must be one of {BASIS_KINDS}, got {kind!r}")


def n_coefficients(n_max, kind="square"):
    if kind == "square":
        return (n_max + 1) ** 2
    if kind == "triangular":
        return (n_max + 1) * (n_max + 2) // 2
    raise ValueError(f"basis kind must be one of {BASIS_KINDS}, got {kind!r}")


@dataclass(frozen=True)
class ShapeletBasis:
    """A shapelet set: scale ``beta`` (arcsec), maximum order, kind, centre (arcsec).

    Hashable and static: it describes *which* functions, never their coefficients.
    """

    beta: float
    n_max: int
    kind: str = "square"
    cx: float = 0.0
    cy: float = 0.0

    def __post_init__(self):
        if not np.isfinite(self.beta) or self.beta <= 0:
            raise InputError(f"shapelet scale beta must be > 0 arcsec, got {self.beta}")
        if int(self.n_max) != self.n_max or self.n_max < 0:
            raise InputError(f"n_max must be an integer >= 0, got {self.n_max}")
        if self.kind not in BASIS_KINDS:
            raise InputError(f"basis kind must be one of {BASIS_KINDS}, got {self.kind!r}")

    @property
    def indices(self):
        return basis_indices(self.n_max, self.kind)

    @property
    def size(self):
        return n_coefficients(self.n_max, self.kind)

    def evaluate(self, x, y):
        """Basis at source-plane points (arcsec): shape ``x.shape + (size,)``."""
        n1, n2 = self.indices
        return shapelet_basis(x - self.cx, y - self.cy, self.beta, n1, n2, self.n_max)
