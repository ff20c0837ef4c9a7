"""Point-spread functions: a validated kernel with its sampling, and analytic presets.

A :class:`PSF` is an odd-sized 2-D kernel, centred on its central pixel, normalised to
unit sum, sampled at ``scale`` arcsec per kernel pixel, and of one of two kinds:

* ``"optical"``: the telescope's PSF before the detector. It must be sampled at the image
  pixel scale divided by an integer ``k >= 1``; the forward model convolves at that
  sub-pixel scale and then integrates over each detector pixel (the pixel response).
* ``"effective"``: an effective PSF (ePSF), which already holds the pixel response
  (what photutils' ``EPSFBuilder`` builds from stars). It must be sampled at the image
  pixel scale; the forward model samples the source at pixel centres and convolves, so
  the pixel response is applied exactly once.

The default kind follows the sampling: finer than the image -> optical, at the image
scale -> effective (``PSFTYPE`` in a FITS header overrides it).

Presets (all optical, built by integrating the analytic profile over each kernel pixel
on a 5x5 sub-grid): :meth:`PSF.gaussian`, :meth:`PSF.moffat`, :meth:`PSF.airy` (circular
aperture with a central obscuration), :meth:`PSF.tmt` (the Thirty Meter Telescope's
segmented pupil, propagated by hcipy) and :meth:`PSF.strehl_mix` (an AO-like PSF: a
diffraction core holding the Strehl fraction of the light plus a seeing halo).
"""

import functools
import hashlib
from dataclasses import dataclass

import numpy as np
from scipy.special import j1

from ..errors import InputError

__all__ = ["PSF", "PSF_KINDS", "ARCSEC_PER_RAD"]

PSF_KINDS = ("optical", "effective")
ARCSEC_PER_RAD = 180.0 / np.pi * 3600.0
_SUB = 5  # sub-samples per kernel pixel and axis when a preset is built

# a PSF read from a user's file must be light centred on its central pixel (the lens's
# light and every lensed ray land where the kernel's centre is): checked by light_problems
CENTRE_TOL_PIX = 0.1  # light centroid off the central pixel [image pixels]: refused above
NEGATIVE_WARN, NEGATIVE_MAX = 0.01, 0.05  # negative pixels' share of the light: warned, refused


@dataclass(frozen=True, eq=False)
class PSF:
    """``kernel`` (m, m), m odd; ``scale`` arcsec per kernel pixel; ``kind``."""

    kernel: np.ndarray
    scale: float
    kind: str = "optical"
    name: str = "user"

    def __post_init__(self):
        k = np.asarray(self.kernel, dtype=float)
        if k.ndim != 2:
            raise InputError(f"a PSF must be a 2-D image, got {k.ndim} dimension(s) (shape {k.shape})")
        if k.shape[0] != k.shape[1] or k.shape[0] % 2 == 0:
            raise InputError(f"a PSF must be square with an odd side (centred on its central pixel), "
                             f"got shape {k.shape}")
        if not np.all(np.isfinite(k)):
            raise InputError(f"the PSF has {int(np.sum(~np.isfinite(k)))} non-finite value(s)")
        total = float(k.sum())
        if not total > 0:
            raise InputError(f"the PSF must have a positive sum, got {total:g}")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise InputError(f"PSFSCALE must be a positive number of arcsec per PSF pixel, got {self.scale!r}")
        if self.kind not in PSF_KINDS:
            raise InputError(f"PSFTYPE must be one of {', '.join(k.upper() for k in PSF_KINDS)}, got {self.kind!r}")
        object.__setattr__(self, "kernel", k / total)
        object.__setattr__(self, "scale", float(self.scale))
        # the kernel's identity: campaign and grid digests record it, equality compares it
        object.__setattr__(self, "kernel_sha256", hashlib.sha256(self.kernel.tobytes()).hexdigest())
        object.__setattr__(self, "_key", (self.kernel.shape, self.kernel_sha256, self.scale, self.kind, self.name))

    # equal (and hashed) by value: two builds of one kernel share the compiled programs and
    # the cached far-field terms that are keyed on the PSF (or on an Instrument holding it)
    def __eq__(self, other):
        return isinstance(other, PSF) and self._key == other._key

    def __hash__(self):
        return hash(self._key)

    # ------------------------------------------------------------------ checks
    def light_problems(self, pixscale=None):
        """``(errors, warnings)`` about the kernel as light on the sky, for a PSF from a
        user's file: its light centroid more than :data:`CENTRE_TOL_PIX` image pixels
        (``pixscale``; kernel pixels if None) off the central pixel, and negative pixels
        holding more than :data:`NEGATIVE_MAX` (refused) or :data:`NEGATIVE_WARN` (warned)
        of the light."""
        k = self.kernel
        errors, warns = [], []
        off = np.arange(self.size) - self.half
        dx, dy = float((k.sum(0) * off).sum()), float((k.sum(1) * off).sum())
        unit = self.scale / pixscale if pixscale else 1.0
        shift = np.hypot(dx, dy) * unit
        if shift > CENTRE_TOL_PIX:
            errors.append(f"the PSF's light centroid is ({1e3 * dx * self.scale:+.2f}, {1e3 * dy * self.scale:+.2f}) mas = "
                          f"{shift:.3g} {'image ' if pixscale else 'kernel '}pixels off its central pixel (at most "
                          f"{CENTRE_TOL_PIX:g} allowed): every ray lands where the kernel's centre is, so an "
                          "off-centre PSF moves the lens against the galaxy; recentre it")
        neg = float(-k[k < 0].sum())
        if neg > 0:
            what = (f"{int(np.sum(k < 0))} negative pixel(s) holding {neg:.3g} of the light (lowest "
                    f"{k.min() / k.max():.3g} of the peak)")
            if neg > NEGATIVE_MAX:
                errors.append(f"the PSF has {what}, more than {NEGATIVE_MAX:g}: a PSF is light; subtract less "
                              "background or clip it at 0")
            elif neg > NEGATIVE_WARN:
                warns.append(f"the PSF has {what}: fitted as given")
        return errors, warns

    # ------------------------------------------------------------------ geometry
    @property
    def size(self):
        return self.kernel.shape[0]

    @property
    def half(self):
        """Kernel half-width in kernel pixels."""
        return self.size // 2

    @property
    def radius(self):
        """Half-width of the kernel [arcsec]."""
        return self.half * self.scale

    def oversampling(self, pixscale):
        """Integer ``k`` with ``scale = pixscale / k``; refused otherwise."""
        k = pixscale / self.scale
        kr = int(round(k))
        if kr < 1 or abs(k - kr) > 1e-6 * k:
            raise InputError(f"PSFSCALE = {self.scale:g}\" is not the image pixel scale {pixscale:g}\" divided by an "
                             f"integer (ratio {k:.6g}): resample the PSF")
        if self.kind == "effective" and kr != 1:
            raise InputError(f"an effective PSF (PSFTYPE = EFFECTIVE) must be sampled at the image pixel scale "
                             f"{pixscale:g}\", got {self.scale:g}\"")
        return kr

    def fwhm(self):
        """FWHM [arcsec]: from the area above half the peak where that spans several
        kernel pixels (within a few per cent for Gaussian and Airy cores); for a barely
        sampled core, from the second moment of its central 7x7 pixels corrected for the
        pixels' own width (exact for a Gaussian)."""
        k = self.kernel
        area = np.sum(k >= 0.5 * k.max()) * self.scale**2
        f_area = float(2.0 * np.sqrt(area / np.pi))
        if f_area >= 3 * self.scale:
            return f_area
        c, h = self.half, min(3, self.half)
        core = k[c - h:c + h + 1, c - h:c + h + 1]
        ax = np.arange(-h, h + 1) * self.scale
        xx, yy = np.meshgrid(ax, ax)
        var = np.sum(core * (xx**2 + yy**2)) / (2 * core.sum()) - self.scale**2 / 12
        return float(np.sqrt(8 * np.log(2) * max(var, 0.0)))

    def check_against(self, pixscale, field):
        """Refuse a PSF that the image cannot represent: FWHM below one sub-pixel, or
        wider than the field."""
        k = self.oversampling(pixscale)
        f = self.fwhm()
        if f < pixscale / k:
            raise InputError(f"the PSF's FWHM {f:.3g}\" is below one (sub-)pixel {pixscale / k:.3g}\": it is not "
                             "resolved; sample it finer or omit it")
        if f > field:
            raise InputError(f"the PSF's FWHM {f:.3g}\" exceeds the {field:.3g}\" field: nothing of the lens "
                             "signal survives; fit a larger field")
        return k

    # ------------------------------------------------------------------ presets
    @staticmethod
    def _render(profile, scale, half):
        """Integrate ``profile(r [arcsec])`` over each kernel pixel (5x5 sub-grid)."""
        n = 2 * half + 1
        sub = ((np.arange(n * _SUB) + 0.5) / _SUB - n / 2.0) * scale
        xx, yy = np.meshgrid(sub, sub)
        img = profile(np.hypot(xx, yy))
        return img.reshape(n, _SUB, n, _SUB).mean(axis=(1, 3))

    @staticmethod
    def _half(extent, scale, max_half=400):
        return int(min(max_half, max(2, np.ceil(extent / scale))))

    @classmethod
    def gaussian(cls, fwhm, scale, half=None):
        """Gaussian of FWHM ``fwhm`` [arcsec], kernel to 3 FWHM."""
        _positive(fwhm, "Gaussian FWHM")
        sigma = fwhm / np.sqrt(8 * np.log(2))
        half = half or cls._half(3 * fwhm, scale)
        return cls(cls._render(lambda r: np.exp(-0.5 * (r / sigma) ** 2), scale, half), scale, "optical",
                   f"gaussian(fwhm={fwhm:g}\")")

    @classmethod
    def moffat(cls, fwhm, beta, scale, half=None):
        """Moffat ``(1 + (r/alpha)^2)^-beta`` of FWHM ``fwhm`` [arcsec], kernel to 5 FWHM."""
        _positive(fwhm, "Moffat FWHM")
        if not beta > 1:
            raise InputError(f"Moffat beta must be > 1 (finite flux), got {beta}")
        alpha = fwhm / (2 * np.sqrt(2 ** (1 / beta) - 1))
        half = half or cls._half(5 * fwhm, scale)
        return cls(cls._render(lambda r: (1 + (r / alpha) ** 2) ** (-beta), scale, half), scale, "optical",
                   f"moffat(fwhm={fwhm:g}\", beta={beta:g})")

    @staticmethod
    def airy_profile(r, diameter_m, wavelength_um, obscuration=0.0):
        """Airy intensity (peak 1) of a circular aperture with a central obscuration
        (linear fraction ``eps``): ``[2J1(x)/x - eps^2 2J1(eps x)/(eps x)]^2 / (1-eps^2)^2``,
        ``x = pi D r / lambda``."""
        x = np.pi * diameter_m * (np.asarray(r) / ARCSEC_PER_RAD) / (wavelength_um * 1e-6)
        x = np.where(x == 0, 1e-12, x)
        amp = 2 * j1(x) / x
        if obscuration > 0:
            e = obscuration
            amp = amp - e * e * 2 * j1(e * x) / (e * x)
        return (amp / (1 - obscuration**2)) ** 2

    @classmethod
    def airy(cls, diameter_m, wavelength_um, scale, obscuration=0.0, half=None):
        """Diffraction-limited PSF of a ``diameter_m`` aperture at ``wavelength_um``;
        kernel to 6 lambda/D (99 % of the light of an unobscured aperture)."""
        _positive(diameter_m, "telescope diameter [m]")
        _positive(wavelength_um, "wavelength [um]")
        if not 0 <= obscuration < 1:
            raise InputError(f"central obscuration must be in [0, 1), got {obscuration}")
        lod = wavelength_um * 1e-6 / diameter_m * ARCSEC_PER_RAD
        half = half or cls._half(6 * lod, scale)
        prof = lambda r: cls.airy_profile(r, diameter_m, wavelength_um, obscuration)  # noqa: E731
        return cls(cls._render(prof, scale, half), scale, "optical",
                   f"airy(D={diameter_m:g} m, lambda={wavelength_um:g} um, obscuration={obscuration:g})")

    @classmethod
    def tmt(cls, wavelength_um, scale, half=None, pupil_pixels=512):
        """Diffraction-limited PSF of the Thirty Meter Telescope's segmented pupil (492
        hexagonal segments, central obscuration, spiders: hcipy's ``make_tmt_aperture``),
        by hcipy's Fraunhofer propagation, integrated over each kernel pixel on the same
        5x5 sub-grid as the analytic presets; kernel to 6 lambda/D (D = 30 m).  Needs the
        optional hcipy (``pip install 'nsmass[psf]'``; in the lock)."""
        _positive(wavelength_um, "wavelength [um]")
        try:
            import hcipy as hc
        except ImportError as exc:  # pragma: no cover - hcipy is in the lock
            raise InputError("the TMT pupil needs hcipy: pip install 'nsmass[psf]'") from exc
        lod = wavelength_um * 1e-6 / 30.0 * ARCSEC_PER_RAD
        half = half or cls._half(6 * lod, scale)
        n = (2 * half + 1) * _SUB
        pupil_grid, aperture = _tmt_pupil(int(pupil_pixels))
        focal = hc.make_uniform_grid([n, n], [n * scale / _SUB / ARCSEC_PER_RAD] * 2, has_center=True)
        field = hc.FraunhoferPropagator(pupil_grid, focal)(hc.Wavefront(aperture, wavelength_um * 1e-6))
        img = np.asarray(field.power, float).reshape(n, n)
        k = img.reshape(2 * half + 1, _SUB, 2 * half + 1, _SUB).mean(axis=(1, 3))
        return cls(k, scale, "optical", f"tmt(lambda={wavelength_um:g} um, hcipy segmented pupil)")

    @classmethod
    def strehl_mix(cls, core, strehl, halo_fwhm):
        """AO-like PSF: ``strehl`` of the light in the diffraction ``core`` (a PSF), the
        rest in a Gaussian seeing halo of FWHM ``halo_fwhm`` [arcsec] (kernel to 2 halo FWHM)."""
        if not 0 < strehl <= 1:
            raise InputError(f"Strehl ratio must be in (0, 1], got {strehl}")
        halo = cls.gaussian(halo_fwhm, core.scale, half=max(core.half, cls._half(2 * halo_fwhm, core.scale)))
        pad = halo.half - core.half
        k = strehl * np.pad(core.kernel, pad) + (1 - strehl) * halo.kernel if pad >= 0 else None
        if k is None:  # core kernel larger than the halo's
            k = strehl * core.kernel + (1 - strehl) * np.pad(halo.kernel, -pad)
        return cls(k, core.scale, "optical", f"strehl {strehl:g}: {core.name} + halo {halo_fwhm:g}\"")


@functools.lru_cache(maxsize=2)
def _tmt_pupil(pixels):
    """hcipy's TMT aperture on a ``pixels``-square grid 30.6 m across (4x4 supersampled)."""
    import hcipy as hc

    grid = hc.make_pupil_grid(pixels, 30.6)
    return grid, hc.evaluate_supersampled(hc.make_tmt_aperture(), grid, 4)


def _positive(v, what):
    if not (np.isfinite(v) and v > 0):
        raise InputError(f"{what} must be finite and > 0, got {v!r}")
