"""Pure, jittable kernels: no configuration objects, no validation, plain arrays in and out.

Everything above this layer (``nsmass.model``, ``nsmass.inference``) is built from these.
"""
