"""Inference on top of :mod:`nsmass.model`: analytic marginal likelihood, fits, campaigns."""
