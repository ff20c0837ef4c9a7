"""Physics of nsmass: pure JAX functions of explicit arguments (no numpyro in here)."""

from .grid import PixelGrid
from .shapelets import ShapeletBasis, basis_indices, n_coefficients

__all__ = ["PixelGrid", "ShapeletBasis", "basis_indices", "n_coefficients"]
