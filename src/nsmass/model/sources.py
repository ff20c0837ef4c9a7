"""A source with real morphology: a galaxy image interpolated on the source plane.

:class:`ImageSource` holds a 2-D surface-brightness stamp on a regular grid of ``scale``
arcsec, centred at ``(cx, cy)``; called at source-plane points it interpolates bilinearly
(``jax.scipy.ndimage.map_coordinates``) and is zero outside the stamp, so it slots into the
simulator wherever an analytic :class:`~nsmass.model.simulate.SourceProfile` does.

:func:`from_stamp` prepares an observed stamp (an HST postage stamp, say) for that role:
the sky pedestal is subtracted, the noise smoothed away with a Gaussian of ``smooth_pix``
stamp pixels (which also blurs the stamp by that much -- the "smooth first and say how" of
``../shared/README``), negative residuals clipped to zero and the result rescaled so that
the stamp spans ``box_arcsec``: real morphology (bulge, arms, clumps) at the size of the
fitted box, which the smooth analytic profiles lack.
"""

import hashlib
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
from jax.scipy.ndimage import map_coordinates

from ..errors import InputError

__all__ = ["ImageSource", "from_stamp"]


@dataclass(frozen=True, eq=False)
class ImageSource:
    """``stamp`` (ny, nx) surface brightness, ``scale`` arcsec per stamp pixel, centre
    ``(cx, cy)`` arcsec from the central pixel of the image; ``name`` for the records."""

    stamp: np.ndarray
    scale: float
    cx: float = 0.0
    cy: float = 0.0
    name: str = "image"

    def __post_init__(self):
        s = np.asarray(self.stamp, dtype=float)
        if s.ndim != 2 or min(s.shape) < 4:
            raise InputError(f"a source stamp must be a 2-D image of at least 4x4 pixels, got shape {s.shape}")
        if not np.all(np.isfinite(s)):
            raise InputError("the source stamp has non-finite values")
        if not s.sum() > 0:
            raise InputError("the source stamp has no positive flux")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise InputError(f"stamp scale must be > 0 arcsec per pixel, got {self.scale!r}")
        object.__setattr__(self, "stamp", s)

    @property
    def kind(self):
        return "image"

    @property
    def extent(self):
        """Stamp size (x, y) in arcsec."""
        ny, nx = self.stamp.shape
        return nx * self.scale, ny * self.scale

    def __call__(self, px, py):
        ny, nx = self.stamp.shape
        # stamp pixel (j, i) centre is at ((i - (nx-1)/2) scale + cx, (j - (ny-1)/2) scale + cy)
        i = (px - self.cx) / self.scale + (nx - 1) / 2.0
        j = (py - self.cy) / self.scale + (ny - 1) / 2.0
        v = map_coordinates(jnp.asarray(self.stamp), [jnp.ravel(j), jnp.ravel(i)], order=1, mode="constant", cval=0.0)
        return v.reshape(jnp.shape(px))

    def identity(self):
        """JSON-able identity (campaign digests, FITS headers)."""
        return {"kind": "image", "name": self.name, "scale": self.scale, "cx": self.cx, "cy": self.cy,
                "shape": list(self.stamp.shape),
                "sha256": hashlib.sha256(np.ascontiguousarray(self.stamp).tobytes()).hexdigest()[:16]}


def from_stamp(stamp, box_arcsec, *, sky=0.0, smooth_pix=1.0, name="image", cx=0.0, cy=0.0):
    """An :class:`ImageSource` from an observed stamp: ``sky`` subtracted, Gaussian-smoothed
    by ``smooth_pix`` stamp pixels (sigma; 0 = none), clipped at zero, its larger side
    rescaled to ``box_arcsec``."""
    from scipy.ndimage import gaussian_filter

    s = np.asarray(stamp, dtype=float) - float(sky)
    if not (np.isfinite(box_arcsec) and box_arcsec > 0):
        raise InputError(f"box size must be > 0 arcsec, got {box_arcsec!r}")
    if smooth_pix < 0:
        raise InputError(f"smoothing must be >= 0 stamp pixels, got {smooth_pix!r}")
    if smooth_pix > 0:
        s = gaussian_filter(s, smooth_pix, mode="nearest")
    s = np.clip(s, 0.0, None)
    return ImageSource(s, float(box_arcsec) / max(s.shape), cx, cy, name)
