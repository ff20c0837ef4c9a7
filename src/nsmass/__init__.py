"""nsmass: neutron-star masses from weak microlensing of background galaxies.

Units: arcsec (angles), pc (distances), Msun (masses), photon counts (images).
Float64 is needed for likelihood work; call ``nsmass.enable_x64()`` (the CLI and the
tests do) -- importing the library never changes JAX's global configuration.

The public API (docs/api.md), each name imported when first used: :func:`read_fits`,
:func:`scan` (one image, as ``nsmass scan``), :func:`scan_frames` and :class:`ScanOptions`
(the pipeline on frames in memory), :func:`fit_pixels` (the pixelated source),
:func:`sample_posterior` and :class:`SamplerConfig` (NUTS), :func:`load_posterior` and
:func:`summarize` (ArviZ), :class:`PSF`, :class:`ImageData`.
"""

import os

__version__ = "0.1.0"

CACHE_ENV = "NSMASS_JAX_CACHE"

# name -> (module, attribute): the public API, imported on first use (``import nsmass`` stays light)
_API = {"read_fits": ("nsmass.observation.io", "read_fits"), "scan": ("nsmass.inference.pipeline", "scan"),
        "scan_frames": ("nsmass.inference.pipeline", "scan_frames"),
        "ScanOptions": ("nsmass.inference.pipeline", "ScanOptions"),
        "fit_pixels": ("nsmass.inference.pixel_source", "fit_pixels"),
        "sample_posterior": ("nsmass.inference.nuts", "sample_posterior"),
        "SamplerConfig": ("nsmass.inference.nuts", "SamplerConfig"),
        "load_posterior": ("nsmass.inference.posterior", "load_netcdf"),
        "summarize": ("nsmass.inference.diagnostics", "summarize"), "PSF": ("nsmass.model.psf", "PSF"),
        "ImageData": ("nsmass.observation.exposure", "ImageData")}
__all__ = ["enable_x64", "enable_compilation_cache", "CACHE_ENV", "__version__", *_API]


def __getattr__(name):
    if name in _API:
        import importlib

        module, attr = _API[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'nsmass' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))


def enable_x64():
    """Switch JAX to float64 (the likelihood needs it: its terms are ~1e5 and differ by ~1)."""
    import jax

    jax.config.update("jax_enable_x64", True)


def enable_compilation_cache(path=None, max_bytes=2**30):
    """Keep XLA's compiled programs on disk so that a second run of the same problem does
    not compile again (compilation is most of a small fit's time).

    ``path``: the folder; default ``$NSMASS_JAX_CACHE``, else ``~/.cache/nsmass/jax``.
    ``NSMASS_JAX_CACHE=off`` disables it.  The CLI calls this; library users opt in.
    Returns the folder used, or None when disabled.
    """
    import jax

    path = path or os.environ.get(CACHE_ENV) or os.path.join(os.path.expanduser("~"), ".cache", "nsmass", "jax")
    if str(path).lower() in ("off", "0", "none", "false"):
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:  # read-only home: run without a cache rather than fail
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_compilation_cache_max_size", int(max_bytes))
    return str(path)
