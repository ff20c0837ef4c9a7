"""Pulsar x galaxy cross-match with proper motions.

* Positions are propagated from each pulsar's ``POSEPOCH`` to the galaxy catalogue's epoch
  with ``SkyCoord.apply_space_motion`` (pulsars without a proper motion stay where they
  are and are flagged ``has_pm = False``; a missing POSEPOCH is taken as J2000 and flagged).
* Existing pair: separation at the catalogue epoch below ``radius``.
* Promising pair: not existing, and the closest approach within ``horizon`` years is below
  ``radius``.  Over a century a pulsar moves < 1', so its track relative to a galaxy is a
  straight line in the galaxy's tangent plane: closest approach at
  ``t* = -(d . mu)/|mu|^2`` (clipped to [0, horizon]).
"""

import warnings

import numpy as np
from erfa import ErfaWarning
from astropy import units as u
from astropy.coordinates import SkyCoord, search_around_sky
from astropy.table import Table
from astropy.time import Time

from ..errors import InputError

__all__ = ["propagate", "closest_approach", "find_pairs"]

J2000_MJD = 51544.5


def propagate(pulsars, epoch):
    """Pulsar positions (SkyCoord, ICRS) at ``epoch`` (astropy Time)."""
    ra = np.asarray(pulsars["ra"], float)
    dec = np.asarray(pulsars["dec"], float)
    pos_ep = np.asarray(pulsars["posepoch"], float)
    pos_ep = np.where(np.isfinite(pos_ep), pos_ep, J2000_MJD)
    has = np.asarray(pulsars["has_pm"], bool)
    out_ra, out_dec = ra.copy(), dec.copy()
    if has.any():
        c = SkyCoord(ra=ra[has] * u.deg, dec=dec[has] * u.deg,
                     pm_ra_cosdec=np.asarray(pulsars["pmra"], float)[has] * u.mas / u.yr,
                     pm_dec=np.asarray(pulsars["pmdec"], float)[has] * u.mas / u.yr,
                     obstime=Time(pos_ep[has], format="mjd"), frame="icrs")
        with warnings.catch_warnings():
            # without a parallax ERFA assumes a large distance ("distance overridden"):
            # exactly the pure proper-motion propagation wanted here
            warnings.simplefilter("ignore", ErfaWarning)
            n = c.apply_space_motion(new_obstime=epoch)
        out_ra[has] = n.ra.deg
        out_dec[has] = n.dec.deg
    return SkyCoord(out_ra * u.deg, out_dec * u.deg, frame="icrs")


def closest_approach(dx, dy, mux, muy, horizon):
    """Closest approach of a straight track: offsets (arcsec) and motion (arcsec/yr).
    Returns ``(t_star [yr, in [0, horizon]], d_min [arcsec])``; no motion -> t* = 0."""
    dx, dy, mux, muy = (np.asarray(v, float) for v in (dx, dy, mux, muy))
    mu2 = mux * mux + muy * muy
    t = np.where(mu2 > 0, -(dx * mux + dy * muy) / np.where(mu2 > 0, mu2, 1.0), 0.0)
    t = np.clip(t, 0.0, horizon)
    return t, np.hypot(dx + mux * t, dy + muy * t)


def find_pairs(pulsars, galaxies, radius=3 * u.arcsec, horizon=100 * u.yr, epoch=Time("J2000")):
    """Existing and promising pulsar-galaxy pairs as a Table (sorted by minimum separation)."""
    radius = u.Quantity(radius, u.arcsec)
    horizon = u.Quantity(horizon, u.yr)
    if radius <= 0:
        raise InputError(f"radius must be > 0, got {radius}")
    if horizon < 0:
        raise InputError(f"horizon must be >= 0, got {horizon}")
    if len(pulsars) == 0 or len(galaxies) == 0:
        return _empty()
    p0 = propagate(pulsars, epoch)
    g = SkyCoord(np.asarray(galaxies["ra"], float) * u.deg, np.asarray(galaxies["dec"], float) * u.deg)
    pm = np.hypot(np.nan_to_num(np.asarray(pulsars["pmra"], float)), np.nan_to_num(np.asarray(pulsars["pmdec"], float)))
    reach = radius + (pm.max() * u.mas / u.yr * horizon).to(u.arcsec)
    ip, ig, sep, _ = search_around_sky(p0, g, reach)
    if len(ip) == 0:
        return _empty()
    dx, dy = g[ig].spherical_offsets_to(p0[ip])
    mux = np.nan_to_num(np.asarray(pulsars["pmra"], float)[ip]) / 1e3
    muy = np.nan_to_num(np.asarray(pulsars["pmdec"], float)[ip]) / 1e3
    t, dmin = closest_approach(dx.to_value(u.arcsec), dy.to_value(u.arcsec), mux, muy, horizon.to_value(u.yr))
    sep = sep.to_value(u.arcsec)
    existing = sep < radius.value
    promising = ~existing & (dmin < radius.value)
    keep = existing | promising
    ip, ig, t, dmin, sep = ip[keep], ig[keep], t[keep], dmin[keep], sep[keep]
    out = Table()
    out["pulsar"] = np.asarray(pulsars["name"])[ip]
    out["galaxy"] = np.asarray(galaxies["name"])[ig]
    out["status"] = np.where(existing[keep], "existing", "promising")
    out["sep_now"] = sep * u.arcsec
    out["sep_min"] = np.where(existing[keep], np.minimum(sep, dmin), dmin) * u.arcsec
    out["t_closest"] = t * u.yr
    out["epoch_closest"] = (epoch + t * u.yr).jyear
    out["has_pm"] = np.asarray(pulsars["has_pm"], bool)[ip]
    out["in_gc"] = np.asarray(pulsars["in_gc"], bool)[ip]
    if "mag" in galaxies.colnames:
        out["mag"] = np.asarray(galaxies["mag"], float)[ig]
    out.meta["epoch"] = epoch.isot
    out.meta["radius_arcsec"] = float(radius.value)
    out.meta["horizon_yr"] = float(horizon.value)
    out.sort("sep_min")
    return out


def _empty():
    return Table(names=["pulsar", "galaxy", "status", "sep_now", "sep_min", "t_closest", "epoch_closest", "has_pm",
                        "in_gc"], dtype=[str, str, str, float, float, float, float, bool, bool])
