"""Lensing probability (Tian & Mao 2012, Sect. 4.1): the sky area swept by all pulsars
and the expected number of galaxies in it.

Swept area in T years: ``sum_i mu_i T x 10 theta_E`` (a strip of width 10 theta_E, the
diameter within which a lens is measurable), pulsars without a proper motion at
10 mas/yr (the peak of the measured distribution).  theta_E is fixed (the paper) or per
pulsar from its distance and an assumed mass.

Galaxy counts: ``N(<K) = 115 arcmin^-2 x 10^(0.3 (K - 23.48))`` -- anchored at the
paper's GalaxyCount value (Ellis & Bland-Hawthorn 2007: 115 arcmin^-2 at K <= 23.48) with
the faint-end K-band slope d log N / dK = 0.3 (Gardner, Cowie & Wainscoat 1993);
``J - K = 1.0`` converts J limits (the paper's UKIRT colour).
"""

import numpy as np

from ..errors import InputError
from ..units import theta_e_from_mass

__all__ = ["swept_area", "galaxy_density", "expected_galaxies", "DEFAULT_PM"]

DEFAULT_PM = 10.0  # mas/yr for pulsars without a measured proper motion
COUNT_ANCHOR = (23.48, 115.0)  # K mag, galaxies per arcmin^2 (paper, GalaxyCount)
COUNT_SLOPE = 0.3
J_MINUS_K = 1.0


def swept_area(pm_mas_yr, years, theta_e=0.01, dist_kpc=None, mass_msun=1.4, width_theta_e=10.0,
               default_pm=DEFAULT_PM):
    """Area (arcsec^2) swept in ``years`` by pulsars with total proper motions
    ``pm_mas_yr`` (NaN = unknown -> ``default_pm``).  ``theta_e``: fixed arcsec, or None to
    use ``dist_kpc`` and ``mass_msun`` per pulsar (pulsars without a distance are skipped
    and counted in the second return value)."""
    if not (np.isfinite(years) and years > 0):
        raise InputError(f"time span must be finite and > 0 yr, got {years}")
    pm = np.asarray(pm_mas_yr, float)
    pm = np.where(np.isfinite(pm), pm, default_pm)
    if theta_e is not None:
        if not theta_e > 0:
            raise InputError(f"theta_E must be > 0 arcsec, got {theta_e}")
        te = np.full(pm.shape, float(theta_e))
        skipped = 0
    else:
        if not (np.isfinite(mass_msun) and mass_msun > 0):
            raise InputError(f"assumed mass must be finite and > 0 Msun, got {mass_msun}")
        d = np.asarray(dist_kpc, float)
        ok = np.isfinite(d) & (d > 0)
        te = np.zeros(pm.shape)
        te[ok] = theta_e_from_mass(mass_msun, d[ok] * 1e3)
        skipped = int((~ok).sum())
    return float(np.sum(pm * 1e-3 * years * width_theta_e * te)), skipped


def galaxy_density(mag, band="K"):
    """Galaxies per arcmin^2 brighter than ``mag``."""
    k = mag - J_MINUS_K if band.upper() == "J" else mag
    if band.upper() not in ("J", "K"):
        raise InputError(f"band must be J or K, got {band!r}")
    k0, n0 = COUNT_ANCHOR
    return float(n0 * 10 ** (COUNT_SLOPE * (k - k0)))


def expected_galaxies(area_arcsec2, density_per_arcmin2):
    return float(area_arcsec2 / 3600.0 * density_per_arcmin2)
