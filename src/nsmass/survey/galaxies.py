"""Galaxy catalogues: any table astropy reads (FITS, VOTable, ECSV, CSV) with
configurable column names, and a thin online path through astroquery (2MASS XSC from
VizieR ``VII/233``)."""

from pathlib import Path

import numpy as np
from astropy import units as u
from astropy.table import Table

from ..errors import InputError

__all__ = ["read_galaxies", "numeric_column", "vizier_2mass_xsc_query", "query_2mass_xsc", "sdss_galaxy_sql", "query_sdss_galaxies"]

TWO_MASS_XSC = "VII/233/xsc"


def read_galaxies(path, ra="ra", dec="dec", mag=None, size=None, name=None, format=None):
    """Read a galaxy catalogue; returns a Table with ``name``, ``ra``, ``dec`` (deg) and
    ``mag``/``size`` (arcsec) where those columns are named."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"no galaxy catalogue at {path}")
    try:
        t = Table.read(path, format=format) if format else Table.read(path)
    except Exception as exc:
        raise InputError(f"{path} could not be read as a table ({exc}); pass --galaxy-format") from exc
    want = {"ra": ra, "dec": dec, "mag": mag, "size": size, "name": name}
    missing = [f"{k}={v!r}" for k, v in want.items() if v is not None and v not in t.colnames]
    if missing:
        raise InputError(f"galaxy catalogue {path.name} has no column(s) {', '.join(missing)}; "
                         f"it has: {', '.join(t.colnames)} (set --ra-col/--dec-col/--mag-col/--size-col)")
    if len(t) == 0:
        raise InputError(f"galaxy catalogue {path.name} has no rows")
    out = Table()
    out["name"] = [str(v) for v in t[name]] if name else [f"gal{i}" for i in range(len(t))]
    r = numeric_column(t, ra, "RA", path.name)
    d = numeric_column(t, dec, "Dec", path.name)
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(d))):
        bad = int(np.argmax(~(np.isfinite(r) & np.isfinite(d))))
        raise InputError(f"galaxy catalogue {path.name}: coordinates are empty or non-finite in row {bad} "
                         f"({out['name'][bad]}): fix or drop those rows")
    if np.any((r < 0) | (r >= 360)) or np.any(np.abs(d) > 90):
        raise InputError("galaxy coordinates out of range: need 0 <= RA < 360 deg and |Dec| <= 90 deg")
    out["ra"] = r * u.deg
    out["dec"] = d * u.deg
    if mag:
        out["mag"] = numeric_column(t, mag, "magnitude", path.name)
    if size:
        out["size"] = numeric_column(t, size, "size", path.name) * u.arcsec
    return out


def numeric_column(t, col, what, source):
    """Column ``col`` as floats; empty (masked) cells become NaN, never 0, and a
    non-numeric column is refused with its name."""
    c = t[col]
    try:
        values = np.array(np.ma.getdata(c), dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{source}: the {what} column {col!r} is not numeric (first value {c[0]!r}); "
                         "nsmass expects degrees for RA/Dec") from exc
    mask = np.ma.getmaskarray(c)
    values[mask] = np.nan
    return values


def _standard_table(t, name, ra, dec, mag, size):
    """nsmass galaxy columns (name, ra/dec deg, mag, size arcsec) from a service's table."""
    out = Table()
    out["name"] = [str(v) for v in t[name]]
    out["ra"] = np.asarray(t[ra], float) * u.deg
    out["dec"] = np.asarray(t[dec], float) * u.deg
    out["mag"] = np.asarray(t[mag], float)
    out["size"] = np.asarray(t[size], float) * u.arcsec
    return out


def _check_cone(ra_deg, dec_deg, radius_arcsec):
    if not (0 <= ra_deg < 360 and -90 <= dec_deg <= 90):
        raise InputError(f"position out of range: RA {ra_deg}, Dec {dec_deg} deg")
    if not radius_arcsec > 0:
        raise InputError(f"radius must be > 0 arcsec, got {radius_arcsec}")


def vizier_2mass_xsc_query(ra_deg, dec_deg, radius_arcsec, row_limit=-1):
    """Arguments for ``astroquery.vizier.Vizier`` to fetch 2MASS XSC sources (VII/233)
    around a position: built separately so they are testable without the network."""
    _check_cone(ra_deg, dec_deg, radius_arcsec)
    return {
        "catalog": TWO_MASS_XSC,
        "columns": ["2MASX", "RAJ2000", "DEJ2000", "Jmag", "Kmag", "r.ext"],
        "row_limit": int(row_limit),
        "center": (float(ra_deg), float(dec_deg)),
        "radius_arcsec": float(radius_arcsec),
    }


def query_2mass_xsc(ra_deg, dec_deg, radius_arcsec):  # pragma: no cover - needs the network
    """2MASS XSC around a position from VizieR, as a :func:`read_galaxies`-style table."""
    from astropy.coordinates import SkyCoord
    from astroquery.vizier import Vizier

    q = vizier_2mass_xsc_query(ra_deg, dec_deg, radius_arcsec)
    v = Vizier(columns=q["columns"], row_limit=q["row_limit"])
    res = v.query_region(SkyCoord(*q["center"], unit="deg"), radius=q["radius_arcsec"] * u.arcsec,
                         catalog=q["catalog"])
    t = res[0] if len(res) else Table(names=q["columns"])
    return _standard_table(t, "2MASX", "RAJ2000", "DEJ2000", "Jmag", "r.ext")


def sdss_galaxy_sql(ra_deg, dec_deg, radius_arcsec, r_max=23.5):
    """SQL for ``astroquery.sdss.SDSS.query_sql``: SDSS photometric galaxies (type 3)
    within ``radius_arcsec`` of a position, brighter than ``r_max`` -- built separately so
    it is testable without the network."""
    _check_cone(ra_deg, dec_deg, radius_arcsec)
    return (
        "SELECT p.objID, p.ra, p.dec, p.r, p.petroR50_r "
        f"FROM dbo.fGetNearbyObjEq({float(ra_deg):.7f}, {float(dec_deg):.7f}, {float(radius_arcsec) / 60.0:.6f}) AS n "
        "JOIN PhotoObj AS p ON n.objID = p.objID "
        f"WHERE p.type = 3 AND p.r < {float(r_max):.2f}"
    )


def query_sdss_galaxies(ra_deg, dec_deg, radius_arcsec, r_max=23.5):  # pragma: no cover - network
    """SDSS galaxies around a position, as a :func:`read_galaxies`-style table."""
    from astroquery.sdss import SDSS

    t = SDSS.query_sql(sdss_galaxy_sql(ra_deg, dec_deg, radius_arcsec, r_max))
    if t is None:
        return Table(names=["name", "ra", "dec", "mag", "size"])
    return _standard_table(t, "objID", "ra", "dec", "r", "petroR50_r")
