"""Analytic source surface-brightness profiles (unnormalised, peak-free shape only).

Angles in arcsec.  The simulator normalises the photon count, so only shapes matter.
"""

import jax.numpy as jnp
import numpy as np
from scipy.special import gammaincinv

__all__ = ["de_vaucouleurs_core", "sersic", "sersic_bn"]


def de_vaucouleurs_core(px, py, r_e, r_c):
    """Tian & Mao (2012) eq. 10: ``exp(-7.67 [sqrt((phi/R_e)^2 + R_c^2)]^(1/4))``.

    ``r_c`` is read in the same dimensionless units as ``phi/R_e`` (the core radius
    divided by R_e): the printed formula adds ``R_c^2`` to ``(phi/R_e)^2``, so a core of
    2 pixels = 0.008" with R_e = 1" enters as 0.008.  Callers pass both in arcsec and
    this function divides (``r_c / r_e``).
    """
    q2 = (px * px + py * py) / (r_e * r_e) + (r_c / r_e) ** 2
    return jnp.exp(-7.67 * q2**0.125)


def sersic_bn(n):
    """b_n with Gamma(2n) = 2 gamma(2n, b_n) (half the light inside R_e).

    Exact (scipy's ``gammaincinv``) for a concrete ``n``; for a traced ``n`` the Ciotti &
    Bertin (1999) asymptotic series (better than 1e-5 relative for n >= 2).
    """
    if isinstance(n, (int, float, np.integer, np.floating)):
        return float(gammaincinv(2.0 * n, 0.5))
    return (
        2.0 * n
        - 1.0 / 3.0
        + 4.0 / (405.0 * n)
        + 46.0 / (25515.0 * n**2)
        + 131.0 / (1148175.0 * n**3)
        - 2194697.0 / (30690717750.0 * n**4)
    )


def sersic(px, py, r_e, n, r_c=0.0, q=1.0, pa=0.0):
    """General Sersic ``exp(-b_n [(r/R_e)^(1/n) - 1])`` with an optional core
    ``r -> sqrt(r^2 + r_c^2)``, axis ratio ``q`` and position angle ``pa`` (radians,
    from +x towards +y)."""
    c, s = jnp.cos(pa), jnp.sin(pa)
    xr = c * px + s * py
    yr = -s * px + c * py
    r2 = xr * xr + (yr / q) ** 2 + r_c * r_c
    bn = sersic_bn(n)
    # r2 == 0 only without a core, at the exact centre: value exp(b_n), gradient
    # of (r^2)^(1/2n) is infinite there for n > 1/2 -> keep it finite with a floor.
    r2 = jnp.maximum(r2, 1e-30)
    return jnp.exp(-bn * ((r2 / (r_e * r_e)) ** (0.5 / n) - 1.0))
