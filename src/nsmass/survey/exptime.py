"""Exposure-time calculator (Tian & Mao 2012, Sect. 4.1 and Table 4).

Photon rate: the paper's zero point, 15 photons s^-1 m^-2 at J = 20 for a 30 %
throughput, scaled as ``10^(-0.4 (J - 20))`` and by ``throughput / 0.3``; collecting area
``pi (D/2)^2 (1 - obscuration^2)`` (obscuration = linear fraction of the diameter).
Only the fraction of the galaxy's light inside the analysis box counts; the sky in the box
is ``box area x 10^(-0.4 mu_sky)`` in the same zero point.

Assumptions that reproduce Table 4 and the two sky ratios within 4 %: TMT = 30 m with no
central obscuration, the galaxy = the paper's eq. 10 profile (R_e = 1", core 0.008"), box
0.28" for Table 4 (its caption) and 0.284" / 0.28" for the ratios 12.5 / 9.0 (as the text
states each).
"""

from dataclasses import dataclass

import numpy as np
from scipy.integrate import quad

from ..errors import InputError
from ..model.simulate import SourceProfile

__all__ = ["Telescope", "TELESCOPES", "photon_rate", "box_fraction", "sky_ratio", "exposure_time", "photons_in_time"]

ZP_RATE = 15.0  # photons s^-1 m^-2 at J = 20 through 30 % throughput (the paper)
ZP_MAG = 20.0
ZP_THROUGHPUT = 0.3


@dataclass(frozen=True)
class Telescope:
    name: str
    diameter_m: float
    obscuration: float = 0.0  # linear fraction of the diameter
    throughput: float = 0.3

    def __post_init__(self):
        if not self.diameter_m > 0:
            raise InputError(f"telescope diameter must be > 0 m, got {self.diameter_m}")
        if not 0 <= self.obscuration < 1:
            raise InputError(f"obscuration must be in [0, 1), got {self.obscuration}")
        if not 0 < self.throughput <= 1:
            raise InputError(f"throughput must be in (0, 1], got {self.throughput}")

    @property
    def area_m2(self):
        return np.pi * (self.diameter_m / 2) ** 2 * (1 - self.obscuration**2)


TELESCOPES = {
    "tmt": Telescope("TMT (paper: 30 m, unobscured)", 30.0, 0.0),
    "elt": Telescope("ELT", 39.3, 0.28),
    "gmt": Telescope("GMT", 24.5, 0.36),
    "keck": Telescope("Keck", 10.0, 0.24),
    "jwst": Telescope("JWST", 6.5, 0.11),
}


def get_telescope(name_or_tel, **override):
    if isinstance(name_or_tel, Telescope):
        tel = name_or_tel
    else:
        key = str(name_or_tel).lower()
        if key not in TELESCOPES:
            raise InputError(f"unknown telescope {name_or_tel!r}: choose one of {', '.join(TELESCOPES)} "
                             "or give --diameter")
        tel = TELESCOPES[key]
    if override:
        tel = Telescope(**{**tel.__dict__, **{k: v for k, v in override.items() if v is not None}})
    return tel


def _magnitude(mag, what="magnitude"):
    if not (np.isfinite(mag) and -10 < mag < 40):
        raise InputError(f"{what} must be a finite magnitude (between -10 and 40), got {mag!r}")
    return float(mag)


def photon_rate(mag, telescope):
    """Photons per second collected from a source of magnitude ``mag`` (J band)."""
    mag = _magnitude(mag, "galaxy J magnitude")
    tel = get_telescope(telescope)
    return ZP_RATE * 10 ** (-0.4 * (mag - ZP_MAG)) * (tel.throughput / ZP_THROUGHPUT) * tel.area_m2


def box_fraction(box_arcsec, source=None, r_max_re=60.0, n=801):
    """Fraction of the source's total light inside a centred square box of side
    ``box_arcsec``: a 2-D Simpson sum over the box over the radial integral to
    ``r_max_re`` effective radii."""
    source = source or SourceProfile()
    if not (np.isfinite(box_arcsec) and box_arcsec > 0):
        raise InputError(f"box size must be > 0 arcsec, got {box_arcsec}")
    prof = lambda r: float(source(np.asarray(r), np.asarray(0.0)))  # noqa: E731
    total = quad(lambda r: 2 * np.pi * r * prof(r), 0, r_max_re * source.r_e, limit=500,
                 points=[source.r_c, 0.1 * source.r_e, source.r_e])[0]
    from scipy.integrate import simpson

    h = box_arcsec / 2
    ax = np.linspace(-h, h, n)
    x, y = np.meshgrid(ax, ax)
    vals = np.asarray(source(x, y))
    inside = simpson(simpson(vals, x=ax, axis=1), x=ax)
    return float(inside / total)


def sky_ratio(mag, sky_mag_arcsec2, box_arcsec, source=None):
    """Sky photons / galaxy photons inside the box."""
    mag = _magnitude(mag, "galaxy J magnitude")
    sky_mag_arcsec2 = _magnitude(sky_mag_arcsec2, "sky surface brightness")
    f = box_fraction(box_arcsec, source)
    return float(box_arcsec**2 * 10 ** (-0.4 * (sky_mag_arcsec2 - mag)) / f)


def exposure_time(mag, photons, telescope="tmt", box_arcsec=0.28, source=None):
    """Seconds to collect ``photons`` galaxy photons inside the box."""
    if not (np.isfinite(photons) and photons > 0):
        raise InputError(f"target photon count must be finite and > 0, got {photons}")
    return float(photons / (photon_rate(mag, telescope) * box_fraction(box_arcsec, source)))


def photons_in_time(mag, seconds, telescope="tmt", box_arcsec=0.28, source=None):
    """Galaxy photons inside the box collected in ``seconds``."""
    if not (np.isfinite(seconds) and seconds > 0):
        raise InputError(f"exposure must be finite and > 0 s, got {seconds}")
    return float(seconds * photon_rate(mag, telescope) * box_fraction(box_arcsec, source))
