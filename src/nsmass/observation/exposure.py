"""One exposure: sky-subtracted counts, variance, mask, pixel scale, the PSF it was taken
through and the sky that was subtracted -- what travels together from the FITS file to
the likelihoods, the simulator's comparison and the NumPyro model.

This is the boundary between files/users and the jitted code: every check that can fail
on real data happens here, once, with a message that names the problem.
"""

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import InputError
from ..model.pixels import PixelGrid

__all__ = ["Exposure", "ImageData"]


@dataclass(frozen=True, eq=False)
class Exposure:
    """``image`` and ``variance`` are ``(ny, nx)`` arrays (counts, counts^2); ``mask``
    is boolean with True = bad pixel (excluded); ``pixscale`` in arcsec; ``psf`` the
    :class:`~nsmass.model.psf.PSF` of this exposure (None: no PSF in the model); ``sky``
    the level subtracted from ``image`` [counts/pixel] where known (``SKYPIX``); ``meta``
    the header keywords nsmass reads.  :func:`nsmass.observation.io.read_fits` builds one from a file,
    :meth:`from_observation` from the simulator; :class:`~nsmass.inference.fit.LensLikelihood`
    and :meth:`nsmass.model.bayes.LensModelSpec.from_exposure` take it whole."""

    image: np.ndarray
    variance: np.ndarray
    pixscale: float
    mask: np.ndarray = None
    meta: dict = field(default_factory=dict)
    psf: object = None  # nsmass.model.psf.PSF of this exposure, or None (no PSF in the model)
    sky: float = None  # counts/pixel subtracted from image, where known
    wcs: object = None  # the celestial astropy.wcs.WCS of the frame, where it has one
    epoch: object = None  # astropy.time.Time of the observation (MJD-OBS / DATE-OBS), where known

    def __post_init__(self):
        img = np.asarray(self.image, dtype=float)
        var = np.asarray(self.variance, dtype=float)
        if img.ndim != 2:
            raise InputError(f"IMAGE must be a 2-D array, got shape {img.shape}")
        if var.shape != img.shape:
            raise InputError(f"VARIANCE shape {var.shape} does not match IMAGE shape {img.shape}")
        if self.mask is None:
            mask = np.zeros(img.shape, bool)
        else:
            mask = np.asarray(self.mask)
            if mask.shape != img.shape:
                raise InputError(f"MASK shape {mask.shape} does not match IMAGE shape {img.shape}")
            mask = mask.astype(bool)
        ps = self.pixscale
        if ps is None or not np.isfinite(ps) or ps <= 0:
            raise InputError(f"PIXSCALE must be a positive number of arcsec, got {ps!r}")
        good = ~mask
        bad_img = good & ~np.isfinite(img)
        if bad_img.any():
            j, i = np.argwhere(bad_img)[0]
            raise InputError(
                f"IMAGE has {int(bad_img.sum())} non-finite unmasked pixel(s), first at row {j}, column {i} "
                "(0-based): mask them (MASK extension, non-zero = bad) or fix the data"
            )
        bad_var = good & ~(np.isfinite(var) & (var > 0))
        if bad_var.any():
            j, i = np.argwhere(bad_var)[0]
            raise InputError(
                f"VARIANCE must be finite and > 0 on unmasked pixels; {int(bad_var.sum())} pixel(s) are not, "
                f"first at row {j}, column {i} (value {var[j, i]!r}): mask them or fix the variance map"
                + (" (a zero variance is what sigma^2 = raw counts gives on a zero-count pixel: use a model "
                   "variance, e.g. nsmass simulate --variance model, or mask those pixels)"
                   if np.any(good & (var == 0)) else "")
            )
        if good.sum() == 0:
            raise InputError("every pixel is masked: nothing to fit")
        if not np.any(img[good] != 0):
            raise InputError("IMAGE is exactly zero on every unmasked pixel: nothing to fit "
                             "(an empty exposure, or the wrong extension?)")
        object.__setattr__(self, "image", img)
        object.__setattr__(self, "variance", var)
        object.__setattr__(self, "mask", mask)
        object.__setattr__(self, "pixscale", float(ps))
        if self.sky is not None:
            sky = float(self.sky)
            if not (np.isfinite(sky) and sky >= 0):
                raise InputError(f"the sky level must be finite and >= 0 counts/pixel, got {self.sky!r}")
            object.__setattr__(self, "sky", sky)
        if self.wcs is not None:
            from .sky import SQUARE_TOL, wcs_pixscale

            ws = wcs_pixscale(self.wcs, "the exposure's WCS")
            if abs(ws - self.pixscale) > SQUARE_TOL * self.pixscale:
                raise InputError(f"PIXSCALE = {self.pixscale:.6g}\" disagrees with the WCS's pixel scale {ws:.6g}\": "
                                 "fix one of them")
        if self.psf is not None:
            from ..model.psf import PSF

            if not isinstance(self.psf, PSF):
                raise InputError("an exposure's psf must be a nsmass.model.psf.PSF")
            self.psf.check_against(self.pixscale, max(self.grid.field))

    @property
    def grid(self):
        ny, nx = self.image.shape
        return PixelGrid(nx, ny, self.pixscale)

    @property
    def weights(self):
        """1/sigma^2, 0 on masked pixels (masked image values are replaced by 0)."""
        w = np.zeros_like(self.variance)
        good = ~self.mask
        w[good] = 1.0 / self.variance[good]
        return w

    @property
    def clean_image(self):
        """The image with masked pixels set to 0 (they carry zero weight)."""
        return np.where(self.mask, 0.0, self.image)

    @property
    def n_good(self):
        return int((~self.mask).sum())

    def lens_offset(self, coord):
        """Offset ``(x, y)`` [pixels from the central pixel] of a sky position (an astropy
        ``SkyCoord``) in this frame, through its WCS; a position outside the frame is refused."""
        from .sky import radec_to_offset

        if self.wcs is None:
            raise InputError("a sky position needs a celestial WCS in the image header (CTYPE/CRVAL/CD keywords): "
                             "this frame has none; give the lens offset in pixels instead")
        px, py = radec_to_offset(self.wcs, self.image.shape, coord)
        if not self.grid.contains(px, py):
            ny, nx = self.image.shape
            raise InputError(f"the sky position {coord.to_string('hmsdms', precision=3)} falls at ({px:.2f}, {py:.2f}) "
                             f"pixels from the central pixel, outside the {nx}x{ny} frame")
        return px, py

    def with_psf(self, psf):
        """The same exposure seen through ``psf`` (None: without one); a new object."""
        return replace(self, psf=psf)

    def instrument(self, supersample=None):
        """The :class:`~nsmass.model.instrument.Instrument` (PSF + pixel response) of this
        exposure, or None without a PSF."""
        if self.psf is None:
            return None
        from ..model.instrument import Instrument

        return Instrument(self.grid, self.psf, supersample=supersample)

    def raw_counts(self, sky=None):
        """Image + sky [counts], 0 on masked pixels: what the Poisson model conditions on.
        ``sky`` [counts/pixel] overrides the exposure's own."""
        s = self.sky if sky is None else float(sky)
        if s is None:
            raise InputError("the raw counts need the sky level that was subtracted (SKYPIX, or give it)")
        return np.where(self.mask, 0.0, self.image + s)

    @classmethod
    def from_observation(cls, obs, psf=None):
        """From :func:`nsmass.model.simulate.simulate` output (``psf``: the fit's PSF)."""
        cfg = obs["config"]
        return cls(np.asarray(obs["image"]), np.asarray(obs["variance"]), cfg.grid.pixscale, psf=psf,
                   sky=float(np.asarray(obs["sky"])) if "sky" in obs else None)


# the earlier name of :class:`Exposure`
ImageData = Exposure
