"""Sky coordinates of a frame: its celestial WCS, its observation epoch and the lens's
offset from the central pixel given its RA/Dec (astropy at this boundary; the jitted code
only ever sees pixel offsets).

Conventions (docs/conventions.md): offsets are in pixels from the central pixel,
``x`` along FITS axis 1 (columns), ``y`` along axis 2 (rows), so the pixel axes -- not
north/east -- are the model's axes: a rotated frame needs no rotation in the model, only in
the conversion here.  The model's pixels are square: a WCS whose two pixel scales differ
by more than :data:`SQUARE_TOL` is refused for fitting (the conversion itself works on any
celestial WCS).
"""

import math
import warnings

import numpy as np

from ..errors import InputError

__all__ = ["frame_wcs", "wcs_pixscale", "wcs_rotation", "frame_epoch", "parse_radec", "radec_to_offset",
           "offset_to_radec", "simple_wcs", "propagate", "SQUARE_TOL"]

SQUARE_TOL = 1e-3  # relative difference of the two pixel scales tolerated as "square"
_WCS_KEYS = ("CTYPE1", "CTYPE2", "CRVAL1", "CRVAL2", "CD1_1", "PC1_1", "CDELT1")


def frame_wcs(header, where):
    """The celestial :class:`astropy.wcs.WCS` of an image header, or None when the header
    has no WCS at all; a WCS that is present but not celestial (e.g. linear or spectral
    axes) is refused, naming ``where``."""
    from astropy.wcs import WCS, FITSFixedWarning

    if not any(k in header for k in _WCS_KEYS):
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FITSFixedWarning)
            w = WCS(header, naxis=2)
    except Exception as exc:  # astropy raises several types for malformed WCS keywords
        raise InputError(f"{where}: the WCS keywords cannot be read: {exc}") from exc
    if not w.has_celestial:
        types = [str(t) for t in w.wcs.ctype]
        if not any(types):
            return None  # only a CDELT/CRVAL pair of an unlabelled linear grid: no sky WCS
        raise InputError(f"{where}: the WCS is not celestial (CTYPE = {types}); nsmass needs RA/Dec axes "
                         "(e.g. RA---TAN, DEC--TAN) or no WCS and a PIXSCALE keyword")
    return w.celestial


def wcs_pixscale(wcs, where, square=True):
    """Pixel scale [arcsec] of a celestial WCS at its reference pixel.  ``square``: refuse
    pixels whose two sides differ by more than :data:`SQUARE_TOL` (the model's pixels are
    square); with ``square=False`` the two scales ``(x, y)`` are returned."""
    from astropy.wcs.utils import proj_plane_pixel_scales

    sx, sy = (float(v) * 3600.0 for v in proj_plane_pixel_scales(wcs))
    if not square:
        return sx, sy
    if abs(sx - sy) > SQUARE_TOL * max(sx, sy):
        raise InputError(f"{where}: the WCS pixels are not square ({sx:.6g}\" x {sy:.6g}\"): nsmass models square "
                         "pixels; resample the frame")
    return 0.5 * (sx + sy)


def wcs_rotation(wcs):
    """Position angle [deg, east of north] of the frame's +y axis, and whether the frame is
    mirrored (east to the *right* of north, ``det CD > 0``) -- for the records."""
    cd = wcs.pixel_scale_matrix
    pa = math.degrees(math.atan2(cd[0, 1], cd[1, 1]))
    return pa, bool(np.linalg.det(cd) > 0)


def frame_epoch(header, where):
    """The observation time of a frame as an :class:`astropy.time.Time` (``MJD-OBS``, else
    ``DATE-OBS`` [with ``TIME-OBS``]; UTC unless ``TIMESYS`` says otherwise), or None."""
    from astropy.time import Time

    scale = str(header.get("TIMESYS", "UTC")).strip().lower()
    if scale not in ("utc", "tt", "tai", "tdb", "tcb", "tcg", "ut1"):
        raise InputError(f"{where}: TIMESYS = {header.get('TIMESYS')!r} is not a time scale astropy knows")
    mjd = date = None
    if "MJD-OBS" in header:
        v = header["MJD-OBS"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{where}: MJD-OBS = {v!r} is not a finite number of days")
        mjd = Time(float(v), format="mjd", scale=scale)
    if "DATE-OBS" in header:
        text = str(header["DATE-OBS"]).strip()
        if "T" not in text and "TIME-OBS" in header:
            text = f"{text}T{str(header['TIME-OBS']).strip()}"
        try:
            date = Time(text, format="isot" if "T" in text else "iso", scale=scale)
        except ValueError as exc:
            raise InputError(f"{where}: DATE-OBS = {header['DATE-OBS']!r} is not an ISO date (YYYY-MM-DD[Thh:mm:ss])") \
                from exc
    if mjd is not None and date is not None and abs((mjd - date).jd) > 1.0:
        raise InputError(f"{where}: DATE-OBS = {header['DATE-OBS']!r} and MJD-OBS = {header['MJD-OBS']!r} are more "
                         "than a day apart: fix one of them")
    return mjd if mjd is not None else date  # MJD-OBS is the more precise where both are given


def parse_radec(ra, dec):
    """An ICRS :class:`~astropy.coordinates.SkyCoord` from two strings: sexagesimal
    (``12:34:56.7 -01:02:03``, ``12h34m56.7s -1d02m03s``) or decimal degrees."""
    from astropy import units as u
    from astropy.coordinates import SkyCoord

    ra, dec = str(ra).strip(), str(dec).strip()
    try:
        fra, fdec = float(ra), float(dec)
    except ValueError:
        fra = fdec = None
    try:
        if fra is not None:
            c = SkyCoord(fra * u.deg, fdec * u.deg, frame="icrs")
        else:
            unit = (u.hourangle, u.deg) if (":" in ra or "h" in ra.lower()) else (u.deg, u.deg)
            c = SkyCoord(ra, dec, unit=unit, frame="icrs")
    except (ValueError, TypeError) as exc:
        raise InputError(f"cannot read the sky position RA={ra!r} Dec={dec!r}: give sexagesimal "
                         "(12:34:56.7 -01:02:03) or decimal degrees") from exc
    if not (np.isfinite(c.ra.deg) and np.isfinite(c.dec.deg)):
        raise InputError(f"the sky position RA={ra!r} Dec={dec!r} is not finite")
    return c


def radec_to_offset(wcs, shape, coord):
    """Offset ``(x, y)`` [pixels from the central pixel] of a sky position in a frame of
    ``shape = (ny, nx)``."""
    ny, nx = shape
    x, y = wcs.world_to_pixel(coord)
    if not (np.isfinite(x) and np.isfinite(y)):
        centre = offset_to_radec(wcs, shape, 0.0, 0.0)
        try:
            sep = f"{coord.separation(centre).deg:.1f} deg from the frame's centre"
        except Exception:  # noqa: BLE001 (a centre in a frame astropy cannot relate)
            sep = "not relatable to the frame's centre"
        frame = getattr(getattr(centre, "frame", None), "name", "?")
        raise InputError(f"the sky position {coord.to_string('hmsdms', precision=3)} cannot be projected into this "
                         f"frame (its WCS is {'/'.join(wcs.wcs.ctype)}, {frame} coordinates; the position is {sep}): "
                         "check the position and the frame's WCS")
    return float(x) - (nx - 1) / 2.0, float(y) - (ny - 1) / 2.0


def offset_to_radec(wcs, shape, px, py):
    """The inverse of :func:`radec_to_offset`: a :class:`~astropy.coordinates.SkyCoord`."""
    ny, nx = shape
    return wcs.pixel_to_world(px + (nx - 1) / 2.0, py + (ny - 1) / 2.0)


def simple_wcs(shape, pixscale, ra_deg, dec_deg, pa_deg=0.0):
    """A gnomonic (TAN) WCS centred on the central pixel: north at position angle
    ``pa_deg`` from the +y axis, east to the left (the sky as seen), square pixels of
    ``pixscale`` arcsec -- what ``nsmass simulate --radec`` writes."""
    from astropy.wcs import WCS

    ny, nx = shape
    w = WCS(naxis=2)
    w.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    w.wcs.crpix = [(nx + 1) / 2.0, (ny + 1) / 2.0]  # FITS pixels are 1-based
    w.wcs.crval = [float(ra_deg), float(dec_deg)]
    s = pixscale / 3600.0
    t = math.radians(pa_deg)
    # columns of CD: the sky step (xi = east, eta = north) of one pixel along +x and +y;
    # +y at position angle t east of north, +x 90 deg clockwise of it (east to the left)
    w.wcs.cd = np.array([[-s * math.cos(t), s * math.sin(t)], [s * math.sin(t), s * math.cos(t)]])
    w.wcs.radesys = "ICRS"
    return w


def propagate(ra_deg, dec_deg, pmra_mas_yr, pmdec_mas_yr, ref_epoch, epoch, parallax_mas=None):
    """The apparent ICRS position at ``epoch`` of a source at ``(ra_deg, dec_deg)`` at
    ``ref_epoch`` (both astropy ``Time``; e.g. a pulsar's timing ``POSEPOCH``) moving with
    proper motion ``(pmra = mu_alpha cos delta, pmdec)`` [mas/yr]: astropy's
    ``SkyCoord.apply_space_motion`` (rigorous space motion).  With ``parallax_mas`` the
    annual parallax displacement is added -- the direction seen from the Earth's
    barycentric position at ``epoch`` (no aberration: frames are registered on the sky, so
    aberration is common to galaxy and lens)."""
    from astropy import units as u
    from astropy.coordinates import CartesianRepresentation, SkyCoord, get_body_barycentric

    for name, v in (("RA", ra_deg), ("Dec", dec_deg), ("pmra", pmra_mas_yr), ("pmdec", pmdec_mas_yr)):
        if not np.isfinite(v):
            raise InputError(f"the source's {name} must be finite, got {v!r}")
    far = parallax_mas is None
    if not far and not (np.isfinite(parallax_mas) and parallax_mas > 0):
        raise InputError(f"a parallax must be finite and > 0 mas, got {parallax_mas!r}")
    # without a parallax the barycentric direction is returned; its distance only sets the
    # (tiny) perspective terms -- 1 kpc keeps the implied tangential speed physical for ERFA
    dist = (1000.0 * u.pc) if far else (1000.0 / parallax_mas) * u.pc
    c = SkyCoord(ra=ra_deg * u.deg, dec=dec_deg * u.deg, pm_ra_cosdec=pmra_mas_yr * u.mas / u.yr,
                 pm_dec=pmdec_mas_yr * u.mas / u.yr, distance=dist, radial_velocity=0 * u.km / u.s,
                 obstime=ref_epoch, frame="icrs")
    moved = c.apply_space_motion(new_obstime=epoch)
    if far:
        return SkyCoord(ra=moved.ra, dec=moved.dec, frame="icrs")
    earth = get_body_barycentric("earth", epoch)
    seen = moved.cartesian.without_differentials() - CartesianRepresentation(earth.xyz.to(u.pc))
    return _radec(seen)


def _radec(cart):
    from astropy.coordinates import SkyCoord, UnitSphericalRepresentation

    sph = cart.represent_as(UnitSphericalRepresentation)
    return SkyCoord(ra=sph.lon, dec=sph.lat, frame="icrs")
