"""An effective PSF from the stars of the user's own frame, built by photutils.

The fit needs the PSF to a few per cent in width (``docs/reproduction/telescope.md``: a
5 % error in the FWHM biases theta_E by up to a few per cent).  The most direct measure
is the stars in the same frame: photutils' ``EPSFBuilder`` (Anderson & King 2000) stacks
them on an oversampled grid, iterating centres and shape.  Its ePSF is the optical PSF
already convolved with the pixel response, so nsmass samples it at the detector's own
pixel offsets (the fraction of a star's light in each pixel) and stores it as an
effective PSF (``PSFTYPE = EFFECTIVE``, ``PSFSCALE = PIXSCALE``): the fit then applies no
second pixel response.

photutils is an optional dependency (``pip install nsmass[psf]``; it is in the lock).
Positions follow nsmass's convention: pixel offsets from the central pixel, x along FITS
axis 1 (columns), y along axis 2 (rows).
"""

import numpy as np

from ..errors import InputError
from ..model.pixels import PixelGrid
from ..model.psf import PSF

__all__ = ["build_epsf", "find_stars"]


def _photutils():
    try:
        from photutils.psf import EPSFBuilder, extract_stars
    except ImportError as exc:  # pragma: no cover - photutils is in the lock
        raise InputError("building a PSF from stars needs photutils: pip install 'nsmass[psf]'") from exc
    return EPSFBuilder, extract_stars


def _background(image, mask):
    from astropy.stats import sigma_clipped_stats

    good = np.ones(image.shape, bool) if mask is None else ~mask
    _, median, std = sigma_clipped_stats(image[good], sigma=3.0)
    return float(median), float(std)


def find_stars(image, n, *, fwhm_pix=2.0, threshold_sigma=5.0, size=15, mask=None):
    """The ``n`` brightest point sources (photutils' ``DAOStarFinder``) at least
    ``size // 2`` pixels from every edge and more than ``size`` pixels from any other
    detected source, as pixel offsets ``(n, 2)`` from the central pixel, brightest first."""
    from photutils.detection import DAOStarFinder

    image = np.asarray(image, float)
    median, std = _background(image, mask)
    if not std > 0:
        raise InputError("the frame has no noise above its median: no stars to find")
    found = DAOStarFinder(fwhm=float(fwhm_pix), threshold=threshold_sigma * std)(image - median, mask=mask)
    if found is None or len(found) == 0:
        raise InputError(f"no stars above {threshold_sigma:g} sigma of the sky in the frame (--fwhm-pix {fwhm_pix:g})")
    names = found.colnames
    col = np.asarray(found["x_centroid" if "x_centroid" in names else "xcentroid"], float)
    row = np.asarray(found["y_centroid" if "y_centroid" in names else "ycentroid"], float)
    flux = np.asarray(found["flux"], float)
    h = size // 2
    ny, nx = image.shape
    inside = (col >= h) & (col <= nx - 1 - h) & (row >= h) & (row <= ny - 1 - h)
    # isolated: no other detected source within a cutout's width (its light would bias the stack)
    cheb = np.maximum(np.abs(col[:, None] - col[None, :]), np.abs(row[:, None] - row[None, :]))
    np.fill_diagonal(cheb, np.inf)
    isolated = cheb.min(axis=1) > size
    keep = [i for i in np.argsort(-flux) if inside[i] and isolated[i]][:n]
    if not keep:
        raise InputError(f"no isolated star at least {h} pixels from the edges (cutout size {size})")
    grid = PixelGrid(nx, ny, 1.0)
    cx, cy = grid.centre
    return np.stack([col[keep] - cx, row[keep] - cy], axis=1)


def build_epsf(image, positions, *, pixscale, size=15, oversampling=2, maxiters=10, mask=None,
               subtract_background=True, name=None):
    """:class:`~nsmass.model.psf.PSF` (effective, at ``pixscale``) from stars at
    ``positions`` (pixel offsets from the central pixel, ``(n, 2)``) of ``image``.

    ``size``: the cutout and kernel size [pixels, odd]; ``oversampling``: the ePSF grid
    per pixel while building; ``subtract_background``: remove the frame's sigma-clipped
    median first (harmless on a sky-subtracted frame).  Returns ``(psf, info)`` with
    the number of stars used and their fitted positions."""
    EPSFBuilder, extract_stars = _photutils()
    from astropy.nddata import NDData
    from astropy.table import Table

    image = np.asarray(image, float)
    if image.ndim != 2:
        raise InputError(f"the frame must be a 2-D image, got shape {image.shape}")
    size = int(size)
    if size < 5 or size % 2 == 0:
        raise InputError(f"the PSF size must be an odd number of pixels >= 5, got {size}")
    if int(oversampling) < 1:
        raise InputError(f"oversampling must be an integer >= 1, got {oversampling!r}")
    pos = np.atleast_2d(np.asarray(positions, float))
    if pos.shape[1] != 2 or pos.shape[0] < 1:
        raise InputError(f"star positions must be (x, y) pairs, got shape {pos.shape}")
    if not np.all(np.isfinite(pos)):
        raise InputError("star positions must be finite")
    ny, nx = image.shape
    cx, cy = PixelGrid(nx, ny, 1.0).centre
    col, row = pos[:, 0] + cx, pos[:, 1] + cy
    h = size // 2
    out = (col < h) | (col > nx - 1 - h) | (row < h) | (row > ny - 1 - h)
    if np.any(out):
        i = int(np.flatnonzero(out)[0])
        raise InputError(f"star {i} at ({pos[i, 0]:g}, {pos[i, 1]:g}) pixels is within {h} pixels of the frame's "
                         f"edge: its {size}x{size} cutout does not fit")
    good = np.ones(image.shape, bool) if mask is None else ~np.asarray(mask, bool)
    if not np.all(np.isfinite(image[good])):
        raise InputError("the frame has non-finite unmasked pixels: mask them")
    data = np.where(good, image, 0.0)
    if subtract_background:
        data = data - _background(image, None if mask is None else np.asarray(mask, bool))[0]
    stars = extract_stars(NDData(data=data, mask=None if mask is None else np.asarray(mask, bool)),
                          Table({"x": col, "y": row}), size=(size, size))
    n = len(stars)
    if n == 0:
        raise InputError("no usable star cutouts")
    builder = EPSFBuilder(oversampling=int(oversampling), maxiters=int(maxiters), progress_bar=False)
    epsf, fitted = builder(stars)
    # the fraction of a star's light in each detector pixel, for a star centred on a pixel;
    # the ePSF's origin is where photutils' recentring left it, so the samples are taken
    # about its light centroid (nsmass's PSF convention: centred on the central pixel)
    off = np.arange(size) - h
    xx, yy = np.meshgrid(off.astype(float), off.astype(float))
    model = epsf.copy()
    model.x_0, model.y_0, model.flux = 0.0, 0.0, 1.0
    for _ in range(3):
        kernel = np.asarray(model(xx, yy), float)
        tot = kernel.sum()
        if not (np.isfinite(tot) and tot > 0):
            break
        dx, dy = float((kernel * xx).sum() / tot), float((kernel * yy).sum() / tot)
        model.x_0, model.y_0 = float(model.x_0.value) - dx, float(model.y_0.value) - dy
    kernel = np.asarray(model(xx, yy), float)
    if not (np.all(np.isfinite(kernel)) and kernel.sum() > 0):
        raise InputError("the ePSF built from these stars is not usable (non-finite or non-positive)")
    psf = PSF(kernel, float(pixscale), "effective", name or f"ePSF from {n} stars (photutils)")
    centres = np.stack([np.asarray(fitted.center_flat)[:, 0] - cx, np.asarray(fitted.center_flat)[:, 1] - cy], 1)
    return psf, {"n_stars": n, "fitted_positions_pix": centres.tolist(), "oversampling": int(oversampling)}
