"""The lens's astrometry: where a moving pulsar is in each frame, how well that is known,
and what its timing says about its distance.

A :class:`LensEphemeris` holds a position at a reference epoch (a pulsar's ``POSEPOCH``),
the proper motion, the parallax and their errors, from the command line
(``--lens-radec`` with ``--pm-mas-yr``), the ATNF catalogue (:func:`from_psrcat`) or a
timing ``.par`` file read by PINT (:func:`from_par`; ecliptic solutions converted to ICRS
by PINT).  :meth:`LensEphemeris.position` propagates it to a frame's epoch
with astropy (:func:`nsmass.observation.sky.propagate`: rigorous space motion plus the annual
parallax); :meth:`LensEphemeris.error_mas` is the position's uncertainty there: the
timing errors of the position and proper motion (``sigma_pos (+) sigma_mu |t - t_0|``)
combined in quadrature with the radio-to-optical frame tie.

The frame tie (default :data:`FRAME_TIE_MAS` = 1 mas, ``--frame-tie-mas``): a timing
position is in the frame of the solar-system ephemeris used for the timing (DE4xx),
whose orientation relative to the ICRF is known to a few tenths of a mas, while the
image's WCS is tied to Gaia (Gaia-CRF3, aligned with ICRF3 to ~0.02 mas); pulsars with
both timing and VLBI positions differ by up to about a mas.  1 mas covers that; the
registration of the frame's own WCS to Gaia stars (often a few mas on a small AO field)
is the user's to add with ``--lens-err``.
"""

import math
import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .psrcat import catalogue
from .distance import NE2025_SIGMA_LN, YMW16_SIGMA_LN, ne2025_available, ne2025_distance_pc

__all__ = ["LensEphemeris", "FRAME_TIE_MAS", "DM_MODELS", "NE2025_SIGMA_LN", "YMW16_SIGMA_LN", "from_psrcat",
           "from_par"]

FRAME_TIE_MAS = 1.0
DM_MODELS = ("auto", "ne2025", "ymw16")


def _opt(v):
    """A finite float, or None (masked, missing or NaN)."""
    if v is None or np.ma.is_masked(v):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


@dataclass(frozen=True)
class LensEphemeris:
    """Astrometry of the lens.  Angles in deg (position) and mas (errors, parallax), proper
    motion in mas/yr (``pmra`` = mu_alpha cos delta), ``ref_epoch`` an astropy ``Time``;
    errors 0 where unknown.  ``dist_dm_kpc``: the catalogue's dispersion-measure distance
    (YMW16 in psrcat >= 1.55); ``origin`` says where the numbers came from."""

    ra_deg: float
    dec_deg: float
    pmra: float = 0.0
    pmdec: float = 0.0
    ref_epoch: object = None
    parallax_mas: float = None
    ra_err_mas: float = 0.0
    dec_err_mas: float = 0.0
    pmra_err: float = 0.0
    pmdec_err: float = 0.0
    parallax_err_mas: float = None
    dm: float = None
    dist_dm_kpc: float = None
    name: str = None
    origin: str = "command line"

    def __post_init__(self):
        for k in ("ra_deg", "dec_deg", "pmra", "pmdec", "ra_err_mas", "dec_err_mas", "pmra_err", "pmdec_err"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise InputError(f"the lens ephemeris's {k} must be a finite number, got {v!r}")
        if self.moving and self.ref_epoch is None:
            raise InputError("a moving lens (proper motion or parallax) needs the epoch of its position "
                             "(POSEPOCH, or --pos-epoch)")

    @property
    def moving(self):
        return bool(self.pmra or self.pmdec or self.parallax_mas)

    @property
    def label(self):
        return self.name or "the lens"

    def position(self, epoch):
        """ICRS ``SkyCoord`` at ``epoch`` (astropy ``Time``; may be None for a lens that does not move)."""
        from astropy.coordinates import SkyCoord

        if not self.moving:
            return SkyCoord(self.ra_deg, self.dec_deg, unit="deg", frame="icrs")
        if epoch is None:
            raise InputError(f"{self.label} moves ({self.pmra:g}, {self.pmdec:g}) mas/yr: each frame needs its "
                             "observation date (DATE-OBS or MJD-OBS in the header) to place it")
        from .sky import propagate

        return propagate(self.ra_deg, self.dec_deg, self.pmra, self.pmdec, self.ref_epoch, epoch,
                         parallax_mas=self.parallax_mas)

    def error_mas(self, epoch, frame_tie_mas=FRAME_TIE_MAS):
        """``(sigma_x, sigma_y)`` [mas] of the position at ``epoch`` (alpha cos delta, delta):
        position and proper-motion errors carried to the epoch, with the frame tie, in quadrature."""
        dt = 0.0 if epoch is None or self.ref_epoch is None else abs((epoch - self.ref_epoch).to_value("yr"))
        sx = math.hypot(math.hypot(self.ra_err_mas, self.pmra_err * dt), frame_tie_mas)
        sy = math.hypot(math.hypot(self.dec_err_mas, self.pmdec_err * dt), frame_tie_mas)
        return sx, sy

    def distance_prior(self, dm_model="auto"):
        """``(DistancePrior, description)`` from the timing: the parallax where it is measured
        (``PX`` +- error), else the dispersion-measure distance as a log-normal, else None.

        ``dm_model``: ``"ne2025"`` (the DM through NE2025, :func:`nsmass.observation.distance.
        ne2025_distance_pc`, width :data:`NE2025_SIGMA_LN`), ``"ymw16"`` (the catalogue's
        ``DIST_DM``, width :data:`YMW16_SIGMA_LN`) or ``"auto"``: NE2025 where mwprop is
        installed, else the catalogue's YMW16 distance.  Both widths are measured against
        parallaxes (see :mod:`nsmass.observation.distance`)."""
        from ..model.priors import DistancePrior

        if dm_model not in DM_MODELS:
            raise InputError(f"the DM model must be one of {', '.join(DM_MODELS)}, got {dm_model!r}")
        if self.parallax_mas is not None and self.parallax_err_mas:
            if self.parallax_mas > 0:
                return (DistancePrior.parallax(self.parallax_mas, self.parallax_err_mas),
                        f"parallax {self.parallax_mas:g} +- {self.parallax_err_mas:g} mas ({self.origin})")
            warnings.warn(f"{self.label}: the parallax {self.parallax_mas:g} +- {self.parallax_err_mas:g} mas "
                          f"({self.origin}) is not positive and gives no distance: the DM distance is used instead",
                          stacklevel=2)
        has_dm = self.dm is not None and self.dm > 0
        if has_dm and (dm_model == "ne2025" or (dm_model == "auto" and ne2025_available())):
            d = ne2025_distance_pc(self.ra_deg, self.dec_deg, self.dm)
            return (DistancePrior.lognormal(d, NE2025_SIGMA_LN),
                    f"DM distance {d:.0f} pc (NE2025 through mwprop, DM = {self.dm:g} pc cm^-3 from {self.origin}; "
                    f"log-normal, sigma_ln = {NE2025_SIGMA_LN})")
        if dm_model != "ne2025" and self.dist_dm_kpc is not None and self.dist_dm_kpc > 0:
            d = 1000.0 * self.dist_dm_kpc
            return (DistancePrior.lognormal(d, YMW16_SIGMA_LN),
                    f"DM distance {d:.0f} pc (YMW16, {self.origin}; log-normal, sigma_ln = {YMW16_SIGMA_LN})")
        return None

    def no_distance_reason(self, dm_model="auto"):
        """Why :meth:`distance_prior` found nothing, for an error message."""
        if not (self.dm is not None and self.dm > 0):
            return f"{self.label} has neither a parallax nor a DM ({self.origin})"
        if dm_model == "ymw16":
            return f"{self.label} has no parallax and no YMW16 DM distance in the catalogue (try --dm-model ne2025)"
        return (f"{self.label} has no parallax; its DM ({self.dm:g} pc cm^-3) gives a distance through NE2025 "
                "once mwprop is installed (pip install mwprop)")

    def to_attrs(self):
        """A flat, JSON/NetCDF-friendly record."""
        out = {"name": self.name, "origin": self.origin, "ra_deg": self.ra_deg, "dec_deg": self.dec_deg,
               "pmra_mas_yr": self.pmra, "pmdec_mas_yr": self.pmdec,
               "ref_epoch_mjd": None if self.ref_epoch is None else float(self.ref_epoch.tdb.mjd),
               "parallax_mas": self.parallax_mas, "parallax_err_mas": self.parallax_err_mas,
               "ra_err_mas": self.ra_err_mas, "dec_err_mas": self.dec_err_mas,
               "pmra_err_mas_yr": self.pmra_err, "pmdec_err_mas_yr": self.pmdec_err,
               "dm": self.dm, "dist_dm_kpc": self.dist_dm_kpc}
        return out


def from_psrcat(name, psrcat=None):
    """The :class:`LensEphemeris` of pulsar ``name`` (J or B name) from the ATNF catalogue:
    a local ``psrcat.db`` (``psrcat``), else online through psrqpy.  Position errors:
    ``RAJ_ERR`` [s of time] -> mas of alpha cos delta, ``DECJ_ERR`` [arcsec] -> mas."""
    import warnings

    from astropy.coordinates import SkyCoord
    from astropy import units as u
    from astropy.time import Time

    t = catalogue(None if psrcat is None else str(psrcat))
    key = str(name).strip().upper()
    rows = [i for i in range(len(t))
            if str(t["PSRJ"][i]).upper() == key or ("PSRB" in t.colnames and str(t["PSRB"][i]).upper() == key)]
    if not rows:
        near = [str(n) for n in t["PSRJ"] if key[:5] and str(n).upper().startswith(key[:5])][:5]
        raise InputError(f"pulsar {name!r} is not in the catalogue ({len(t)} pulsars"
                         + (f"; similar names: {', '.join(near)}" if near else "") + ")")
    r = t[rows[0]]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c = SkyCoord(str(r["RAJ"]), str(r["DECJ"]), unit=(u.hourangle, u.deg), frame="icrs")

    def get(k):
        return _opt(r[k]) if k in t.colnames else None

    pe = get("POSEPOCH")
    cosd = math.cos(c.dec.rad)
    pmra, pmdec = get("PMRA"), get("PMDEC")
    return LensEphemeris(
        ra_deg=float(c.ra.deg), dec_deg=float(c.dec.deg), pmra=pmra or 0.0, pmdec=pmdec or 0.0,
        ref_epoch=None if pe is None else Time(pe, format="mjd", scale="tdb"),
        parallax_mas=get("PX"), ra_err_mas=(get("RAJ_ERR") or 0.0) * 15e3 * cosd,
        dec_err_mas=(get("DECJ_ERR") or 0.0) * 1e3, pmra_err=get("PMRA_ERR") or 0.0,
        pmdec_err=get("PMDEC_ERR") or 0.0, parallax_err_mas=get("PX_ERR"), dm=get("DM"),
        dist_dm_kpc=get("DIST_DM"), name=str(r["PSRJ"]),
        origin="ATNF psrcat" + (f" ({psrcat})" if psrcat is not None else ", online"))



def from_par(path):
    """The :class:`LensEphemeris` of a pulsar timing solution (a ``.par`` file) read with
    PINT: ``RAJ``/``DECJ`` (or ``ELONG``/``ELAT``, converted to ICRS by PINT), ``PMRA``/
    ``PMDEC``, ``PX``, ``POSEPOCH`` (else ``PEPOCH``), ``DM`` and their uncertainties."""
    from pathlib import Path

    from astropy.time import Time

    path = Path(path)
    if not path.is_file():
        raise InputError(f"no such timing solution (.par file): {path}")
    try:
        import pint.logging

        pint.logging.setup(level="ERROR")
        from pint.models import get_model
    except ImportError:  # pragma: no cover - the timing extra is in the lock
        raise InputError("reading a .par file needs PINT (pip install 'nsmass[timing]')") from None
    try:
        m = get_model(str(path))
    except Exception as exc:  # PINT raises many kinds on a malformed file
        raise InputError(f"{path} could not be read as a timing solution by PINT: {exc}") from None
    if "AstrometryEcliptic" in m.components:
        m = m.as_ICRS()
    if "AstrometryEquatorial" not in m.components or m.RAJ.quantity is None or m.DECJ.quantity is None:
        raise InputError(f"{path} has no position (RAJ/DECJ or ELONG/ELAT): it cannot place the lens")

    def val(name, unit):
        p = getattr(m, name, None)
        return None if p is None or p.quantity is None else float(p.quantity.to_value(unit))

    def err(name, unit):
        p = getattr(m, name, None)
        return 0.0 if p is None or p.uncertainty is None else float(p.uncertainty.to_value(unit))

    import astropy.units as u

    dec = m.DECJ.quantity
    cosd = math.cos(float(dec.to_value(u.rad)))
    epoch = None
    for key in ("POSEPOCH", "PEPOCH"):
        p = getattr(m, key, None)
        if p is not None and p.quantity is not None:
            epoch = Time(p.quantity).tdb  # PINT gives epochs as Time
            break
    name = getattr(m, "PSR", None)
    return LensEphemeris(
        ra_deg=float(m.RAJ.quantity.to_value(u.deg)), dec_deg=float(dec.to_value(u.deg)),
        pmra=val("PMRA", u.mas / u.yr) or 0.0, pmdec=val("PMDEC", u.mas / u.yr) or 0.0,
        ref_epoch=epoch,
        parallax_mas=val("PX", u.mas) or None,
        ra_err_mas=err("RAJ", u.hourangle) * 15 * 3.6e6 * cosd, dec_err_mas=err("DECJ", u.deg) * 3.6e6,
        pmra_err=err("PMRA", u.mas / u.yr), pmdec_err=err("PMDEC", u.mas / u.yr),
        parallax_err_mas=err("PX", u.mas) or None, dm=val("DM", u.pc / u.cm**3),
        name=None if name is None or name.value is None else str(name.value), origin=f"timing solution {path.name} (PINT)")
