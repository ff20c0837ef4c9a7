"""Pulsars from the ATNF catalogue (Manchester et al. 2005) through psrqpy.

Online by default (psrqpy downloads and caches the catalogue), or offline from a local
``psrcat.db`` (``loadfromdb``).  Returns an astropy Table with uniform columns:
``name``, ``ra``, ``dec`` (deg, ICRS), ``pmra`` (mu_alpha cos delta) and ``pmdec``
(mas/yr, NaN where unknown), ``has_pm``, ``posepoch`` (MJD), ``dist`` (kpc), ``assoc``,
``in_gc`` (globular-cluster association).
"""


import numpy as np
from astropy.coordinates import SkyCoord
from astropy.table import Table
from astropy import units as u

from ..errors import InputError
from ..observation.psrcat import PARAMS, catalogue, read_psrcat  # (one reader and one parameter list)

__all__ = ["load_pulsars", "read_psrcat", "pulsar_table", "PARAMS"]


def _col(t, name, fill=np.nan):
    if name not in t.colnames:
        return np.full(len(t), fill)
    c = t[name]
    if hasattr(c, "filled"):
        c = c.filled(fill)
    try:
        return np.asarray(c, dtype=float)
    except (TypeError, ValueError):
        return np.array([fill if (v is None or str(v) in ("", "--", "nan")) else v for v in c], dtype=float)


def pulsar_table(raw):
    """Normalise a psrqpy/psrcat table (columns PSRJ, RAJ, DECJ, ...) to nsmass columns."""
    for need in ("PSRJ", "RAJ", "DECJ"):
        if need not in raw.colnames:
            raise InputError(f"pulsar table lacks column {need} (has: {', '.join(raw.colnames)})")
    ra = [str(v) for v in raw["RAJ"]]
    dec = [str(v) for v in raw["DECJ"]]
    try:
        c = SkyCoord(ra, dec, unit=(u.hourangle, u.deg), frame="icrs")
    except ValueError as exc:
        raise InputError(f"unparseable pulsar coordinates: {exc}") from exc
    out = Table()
    out["name"] = [str(v) for v in raw["PSRJ"]]
    out["ra"] = c.ra.deg
    out["dec"] = c.dec.deg
    out["pmra"] = _col(raw, "PMRA")
    out["pmdec"] = _col(raw, "PMDEC")
    out["has_pm"] = np.isfinite(out["pmra"]) & np.isfinite(out["pmdec"])
    out["posepoch"] = _col(raw, "POSEPOCH")
    out["dist"] = _col(raw, "DIST")
    assoc = [str(v) if "ASSOC" in raw.colnames else "" for v in (raw["ASSOC"] if "ASSOC" in raw.colnames else out["name"])]
    assoc = [a if a not in ("--", "nan", "None") else "" for a in assoc]
    out["assoc"] = assoc
    out["in_gc"] = np.array(["GC" in a for a in assoc], bool)
    out["ra"].unit = out["dec"].unit = u.deg
    out["pmra"].unit = out["pmdec"].unit = u.mas / u.yr
    out["dist"].unit = u.kpc
    return out


def load_pulsars(psrcat=None):
    """The ATNF catalogue: from ``psrcat`` (a local psrcat.db path) or online via psrqpy."""
    return pulsar_table(catalogue(None if psrcat is None else str(psrcat)))
