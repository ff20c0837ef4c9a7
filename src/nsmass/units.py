"""Mass <-> Einstein radius with astropy constants (the only place units are converted).

theta_E^2 = 4 G M / c^2 * (D_S - D_L) / (D_L D_S); with the source far behind the lens
(D_S -> infinity, the default) theta_E^2 = 4 G M / (c^2 D_L), i.e.
theta_E ~ 0.0902" sqrt((M/Msun) / (D_L/pc)) (the paper's eq. 1 rounds it to 0.09").
Inputs and outputs are plain floats in arcsec, Msun and pc.
"""

import numpy as np
from astropy import constants as const
from astropy import units as u

__all__ = ["theta_e_from_mass", "mass_from_theta_e", "THETA_E_1MSUN_1PC"]


def _dist_factor(d_l_pc, d_s_pc):
    d_l = np.asarray(d_l_pc, float)
    if np.any(~np.isfinite(d_l) | (d_l <= 0)):
        raise ValueError(f"lens distance must be > 0 pc, got {d_l_pc!r}")
    if d_s_pc is None:
        return 1.0 / d_l
    d_s = np.asarray(d_s_pc, float)
    if np.any(d_s <= d_l):
        raise ValueError(f"source distance ({d_s_pc!r} pc) must exceed the lens distance ({d_l_pc!r} pc)")
    return (d_s - d_l) / (d_l * d_s)


_K = (4 * const.G * const.M_sun / const.c**2 / u.pc).decompose().value  # rad^2 per (Msun/pc)
THETA_E_1MSUN_1PC = float(np.sqrt(_K) * u.rad.to(u.arcsec))  # 0.0902 arcsec


def theta_e_from_mass(mass_msun, d_l_pc, d_s_pc=None):
    """Einstein radius [arcsec] of a point mass [Msun] at D_L [pc] (source at D_S, default infinity)."""
    m = np.asarray(mass_msun, float)
    if np.any(~np.isfinite(m) | (m <= 0)):
        raise ValueError(f"mass must be > 0 Msun, got {mass_msun!r}")
    return THETA_E_1MSUN_1PC * np.sqrt(m * _dist_factor(d_l_pc, d_s_pc))


def mass_from_theta_e(theta_e_arcsec, d_l_pc, d_s_pc=None):
    """Mass [Msun] of a point lens with Einstein radius theta_E [arcsec] at D_L [pc]."""
    t = np.asarray(theta_e_arcsec, float)
    if np.any(~np.isfinite(t) | (t <= 0)):
        raise ValueError(f"theta_E must be > 0 arcsec, got {theta_e_arcsec!r}")
    return (t / THETA_E_1MSUN_1PC) ** 2 / _dist_factor(d_l_pc, d_s_pc)
