"""nsmass: neutron-star masses from weak microlensing of background galaxies.

Units: arcsec (angles), pc (distances), Msun (masses), photon counts (images).
Float64 is needed for likelihood work; call ``nsmass.enable_x64()`` (the CLI and the
tests do) -- importing the library never changes JAX's global configuration.
"""

__version__ = "0.1.0"


def enable_x64():
    """Switch JAX to float64 (the likelihood needs it: its terms are ~1e5 and differ by ~1)."""
    import jax

    jax.config.update("jax_enable_x64", True)
