"""The named 30-m PSFs, defined once: the bands, the aperture and the AO error budget that
every study, preset default and test draws from.

* :data:`BANDS_UM`: J, H, K central wavelengths [um];
* :data:`DIAMETER_M`: the aperture (TMT, 30 m) and :data:`OBSCURATION` (NFIRAOS-like);
* :func:`marechal`: the Strehl of an RMS wavefront error (TMT/NFIRAOS: 193 nm on axis gives
  0.39 / 0.58 / 0.74 in J / H / K);
* :func:`diffraction_limited`: the band's Airy pattern (``factor`` scales the wavelength, for
  a PSF deliberately too wide or narrow);
* :func:`adaptive_optics`: an obscured Airy core holding the Strehl plus a Moffat halo
  (beta 2.5, FWHM 60 mas) -- the real-galaxy study's PSFs.
"""

import numpy as np

from ..errors import InputError
from .psf import PSF

__all__ = ["BANDS_UM", "DIAMETER_M", "OBSCURATION", "RMS_NM", "HALO_FWHM", "marechal", "diffraction_limited",
           "adaptive_optics"]

BANDS_UM = {"J": 1.25, "H": 1.65, "K": 2.2}
DIAMETER_M = 30.0
OBSCURATION = 0.1
RMS_NM = 193.0  # NFIRAOS on-axis wavefront error
HALO_FWHM = 0.06  # arcsec, the seeing-limited halo of the AO PSFs
HALO_BETA = 2.5


def _wavelength(band):
    try:
        return BANDS_UM[band]
    except KeyError:
        raise InputError(f"unknown band {band!r}: choose from {', '.join(BANDS_UM)}") from None


def marechal(wavelength_um, rms_nm=RMS_NM):
    """Strehl ``exp(-(2 pi sigma / lambda)^2)`` of an RMS wavefront error ``rms_nm``."""
    return float(np.exp(-(2 * np.pi * rms_nm * 1e-3 / wavelength_um) ** 2))


def diffraction_limited(band, scale, factor=1.0):
    """The band's unobscured Airy pattern through 30 m, sampled at ``scale`` [arcsec]."""
    return PSF.airy(DIAMETER_M, _wavelength(band) * factor, scale)


def adaptive_optics(band, scale, half_arcsec=0.1, strehl=None):
    """An AO PSF of the band: an obscured Airy core holding ``strehl`` (default: Marechal
    of :data:`RMS_NM`) of the light plus a Moffat halo, ``half_arcsec`` in radius."""
    lam = _wavelength(band)
    half = int(np.ceil(half_arcsec / scale))
    core = PSF.airy(DIAMETER_M, lam, scale, obscuration=OBSCURATION, half=half).kernel
    halo = PSF.moffat(HALO_FWHM, HALO_BETA, scale, half=half).kernel
    s = marechal(lam) if strehl is None else float(strehl)
    return PSF(s * core + (1 - s) * halo, scale, "optical", f"{band}: Strehl {s:.2f} Airy + Moffat halo")
