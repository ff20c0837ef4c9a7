"""nsmass: neutron-star masses from weak microlensing of background galaxies.

Units: arcsec (angles), pc (distances), Msun (masses), photon counts (images).
Float64 is needed for likelihood work; call ``nsmass.enable_x64()`` (the CLI and the
tests do) -- importing the library never changes JAX's global configuration.
"""

import os

__version__ = "0.1.0"

CACHE_ENV = "NSMASS_JAX_CACHE"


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
