"""Pixel grids and the package's axis convention.

* Image arrays are ``(ny, nx)`` numpy arrays, exactly as FITS data is read by astropy:
  axis 1 of the FITS file (columns, NAXIS1) is ``x``, axis 2 (rows, NAXIS2) is ``y``.
* Positions are offsets **from the central pixel**: pixel (row j, column i) is at
  ``x = (i - (nx-1)/2) * pixscale``, ``y = (j - (ny-1)/2) * pixscale`` arcsec.  The
  paper's "lens at (2.5, -2.5) pixels" is x = +2.5, y = -2.5 in this frame.
* Flattened pixel vectors are row-major (``image.ravel()``).
"""

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["PixelGrid", "validate_lens"]


@dataclass(frozen=True)
class PixelGrid:
    """A regular grid of ``nx`` x ``ny`` pixels of side ``pixscale`` arcsec."""

    nx: int = 71
    ny: int = 71
    pixscale: float = 0.004

    def __post_init__(self):
        if int(self.nx) != self.nx or int(self.ny) != self.ny or self.nx < 1 or self.ny < 1:
            raise InputError(f"grid size must be positive integers, got {self.nx} x {self.ny}")
        if not np.isfinite(self.pixscale) or self.pixscale <= 0:
            raise InputError(f"pixel scale must be > 0 arcsec, got {self.pixscale}")

    @property
    def shape(self):
        return (self.ny, self.nx)

    @property
    def npix(self):
        return self.nx * self.ny

    @property
    def centre(self):
        """(column, row) index of the reference point (may be half-integer)."""
        return (self.nx - 1) / 2.0, (self.ny - 1) / 2.0

    @property
    def field(self):
        """Field size (x, y) in arcsec."""
        return self.nx * self.pixscale, self.ny * self.pixscale

    def axes(self):
        """1-D pixel-centre coordinates ``(x[nx], y[ny])`` in arcsec."""
        cx, cy = self.centre
        x = (np.arange(self.nx) - cx) * self.pixscale
        y = (np.arange(self.ny) - cy) * self.pixscale
        return x, y

    def coordinates(self, supersample=1):
        """Pixel-centre coordinates ``(x, y)``, each ``(ny, nx)`` arcsec, or with
        ``supersample = s > 1`` arrays ``(ny, nx, s*s)`` of sub-pixel centres."""
        x, y = self.axes()
        xx, yy = np.meshgrid(x, y)  # (ny, nx): xx varies along columns
        s = int(supersample)
        if s < 1:
            raise InputError(f"supersample must be >= 1, got {supersample}")
        if s == 1:
            return xx, yy
        off = ((np.arange(s) + 0.5) / s - 0.5) * self.pixscale
        ox, oy = np.meshgrid(off, off)
        return xx[..., None] + ox.ravel(), yy[..., None] + oy.ravel()

    def pix_to_arcsec(self, px, py):
        """Offsets in pixels from the central pixel -> arcsec."""
        return px * self.pixscale, py * self.pixscale

    def arcsec_to_pix(self, x, y):
        return x / self.pixscale, y / self.pixscale

    def contains(self, px, py):
        """Whether an offset (pixels from the central pixel) lies inside the field."""
        cx, cy = self.centre
        return bool(-cx - 0.5 <= px <= cx + 0.5 and -cy - 0.5 <= py <= cy + 0.5)

    def distance_to_nearest_centre(self, px, py):
        """Distance in pixels from an offset to the nearest pixel centre."""
        cx, cy = self.centre
        i = np.clip(np.round(px + cx), 0, self.nx - 1) - cx
        j = np.clip(np.round(py + cy), 0, self.ny - 1) - cy
        return float(np.hypot(px - i, py - j))


def validate_lens(grid, lens_pix, tol_pix=1e-6, inside=True):
    """Lens offset (pixels from the central pixel) must be inside the field (unless
    ``inside=False``: one of several frames, in which the lens may lie off the frame) and
    not on a pixel centre (where the point-mass deflection is singular)."""
    px, py = (float(v) for v in lens_pix)
    if not (np.isfinite(px) and np.isfinite(py)):
        raise InputError(f"lens position must be finite, got ({px}, {py}) pixels")
    if inside and not grid.contains(px, py):
        cx, cy = grid.centre
        raise InputError(
            f"lens at ({px:g}, {py:g}) pixels is outside the {grid.nx}x{grid.ny} field "
            f"(x in [{-cx - 0.5:g}, {cx + 0.5:g}], y in [{-cy - 0.5:g}, {cy + 0.5:g}] pixels from the central pixel)"
        )
    if grid.distance_to_nearest_centre(px, py) < tol_pix:
        raise InputError(
            f"lens at ({px:g}, {py:g}) pixels lies on a pixel centre, where the point-mass deflection is "
            "singular: give its position to sub-pixel precision (the paper uses half-integer offsets such as 2.5)"
        )
    return px, py
