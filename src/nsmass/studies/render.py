"""An independent renderer for validation: lenstronomy 1.14 draws the lensed galaxy.

Bias studies must not fit images made by nsmass's own simulator, which shares ``deflect``
and the PSF rendering with the fit (a shared bug would cancel).  :func:`render_lensed`
asks lenstronomy for the image of a source behind a point lens through a PSF, set up so
that its numerics are exact enough to be a reference (its defaults are not: no padding,
and only the central 5 x 5 pixels convolved at the sub-pixel scale put its image ~9 % of
the peak from the exact one):

* the field padded by ``pad_arcsec`` (light from outside the box spills in) and cropped;
* ray tracing on ``supersample`` x ``supersample`` sub-pixels;
* the *whole* kernel convolved at the sub-pixel scale (``supersampling_kernel_size``
  covering the kernel).

Sources: lenstronomy's ``INTERPOL`` (a real galaxy's stamp, bicubic) or ``SHAPELETS``
(lenstronomy's own shapelet code, for a source that lies exactly in a basis).  lenstronomy
is a test/validation dependency (in ``environment.lock``), imported only here.
"""

import numpy as np

from ..errors import InputError

__all__ = ["render_lensed", "stamp_source", "shapelet_source", "pad_to_pixels"]


def stamp_source(stamp, span_arcsec, *, rotation=0.0, cx=0.0, cy=0.0):
    """lenstronomy ``INTERPOL`` source: ``stamp`` (surface brightness, any units) whose
    larger side spans ``span_arcsec``, rotated by ``rotation`` [rad]."""
    s = np.asarray(stamp, float)
    if s.ndim != 2 or not np.all(np.isfinite(s)) or not s.sum() > 0:
        raise InputError("a source stamp must be a finite 2-D image with positive flux")
    return "INTERPOL", {"image": s, "amp": 1.0, "center_x": cx, "center_y": cy, "phi_G": float(rotation),
                        "scale": float(span_arcsec) / max(s.shape)}


def shapelet_source(coefficients, n_max, beta, cx=0.0, cy=0.0):
    """lenstronomy ``SHAPELETS`` source (its own triangular ordering and normalisation)."""
    return "SHAPELETS", {"amp": np.asarray(coefficients, float), "n_max": int(n_max), "beta": float(beta),
                         "center_x": cx, "center_y": cy}


def pad_to_pixels(kernel, supersample):
    """``(kernel, n_pixels)``: ``kernel`` (sampled at pixel / ``supersample``) zero-padded to an
    odd number of whole pixels, as lenstronomy degrades it to pixels, normalised to unit sum."""
    k = np.asarray(kernel, float)
    size = int(np.ceil(k.shape[0] / supersample))
    size += 1 - size % 2
    k = np.pad(k, (size * supersample - k.shape[0]) // 2)
    return k / k.sum(), size


def render_lensed(source, theta_e, lens_xy, *, npix=41, pixscale=0.004, kernel=None, supersample=5,
                  pad_arcsec=0.1):
    """Noise-free image ``(npix, npix)`` of ``source`` (a ``(name, kwargs)`` pair from
    :func:`stamp_source`/:func:`shapelet_source`) lensed by a point mass of Einstein radius
    ``theta_e`` at ``lens_xy`` [arcsec from the central pixel], through ``kernel`` (sampled
    at ``pixscale / supersample``, odd side, or None).  Units: lenstronomy's (surface
    brightness times pixel area); rescale to photons."""
    try:
        from lenstronomy.Data.imaging_data import ImageData
        from lenstronomy.Data.psf import PSF
        from lenstronomy.ImSim.image_model import ImageModel
        from lenstronomy.LensModel.lens_model import LensModel
        from lenstronomy.LightModel.light_model import LightModel
    except ImportError as exc:  # pragma: no cover - in the lock
        raise InputError("the validation renderer needs lenstronomy 1.14: pip install 'lenstronomy==1.14.*'") from exc
    pad = int(np.ceil(pad_arcsec / pixscale))
    n = npix + 2 * pad
    c = (n - 1) / 2
    data = ImageData(image_data=np.zeros((n, n)), transform_pix2angle=np.eye(2) * pixscale,
                     ra_at_xy_0=-c * pixscale, dec_at_xy_0=-c * pixscale)
    if kernel is None:
        psf = PSF(psf_type="NONE")
        numerics = {"supersampling_factor": int(supersample), "supersampling_convolution": False}
    else:
        k = np.asarray(kernel, float)
        if k.ndim != 2 or k.shape[0] != k.shape[1] or k.shape[0] % 2 == 0:
            raise InputError(f"the kernel must be square with an odd side, got shape {k.shape}")
        k, size = pad_to_pixels(k, supersample)
        psf = PSF(psf_type="PIXEL", kernel_point_source=k, point_source_supersampling_factor=supersample)
        numerics = {"supersampling_factor": int(supersample), "supersampling_convolution": True,
                    "supersampling_kernel_size": size}
    name, kw = source
    model = ImageModel(data, psf, lens_model_class=LensModel(["POINT_MASS"]), source_model_class=LightModel([name]),
                       kwargs_numerics=numerics)
    img = model.image(kwargs_lens=[{"theta_E": float(theta_e), "center_x": float(lens_xy[0]),
                                    "center_y": float(lens_xy[1])}], kwargs_source=[kw])
    return np.asarray(img[pad:pad + npix, pad:pad + npix], float)
