"""The forward model of nsmass.

The physics -- ``core/`` kernels, ``grid``, ``shapelets``, ``design``, ``image``,
``simulate`` -- is pure JAX functions of explicit arguments and never imports numpyro.
The probabilistic model built on it, ``bayes`` (the NumPyro generative model) and
``priors`` (its prior sites), is the one place in ``model/`` where numpyro enters; it is
imported only when asked for, never by this package's ``__init__``.
"""

from .pixels import PixelGrid
from .shapelets import ShapeletBasis, basis_indices, n_coefficients

__all__ = ["PixelGrid", "ShapeletBasis", "basis_indices", "n_coefficients"]
