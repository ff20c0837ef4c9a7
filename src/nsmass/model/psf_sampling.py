"""A PSF sampled finer than the fit needs, resampled to the coarsest sampling that keeps it.

A user's PSF file may be sampled at 0.8 mas for 4-mas pixels (k = 5 cells per pixel): the
fit would then sample the sky on 5 x 5 sub-pixels and convolve at 0.8 mas, ~6x the work of
3 x 3 for the same image.  :func:`coarsest_sampling` tries k' = 3, 4, ... < k and keeps the
first (the coarsest) for which

* **the point-source image holds**: the image of a point source through the resampled PSF
  and the pixel response (what the detector records: the effective PSF), at a grid of
  sub-pixel positions, is within ``tol`` (default 1 %) of its peak of the given sampling's;
* **the core stays sampled**: at least :data:`CELLS_PER_FWHM` cells across its FWHM;

never coarser than 3 x 3 sub-pixels (the lensed galaxy near the lens needs them whatever
the PSF: :data:`MIN_CELLS_PER_PIXEL`).  Resampling (:func:`resample`) interpolates the
enclosed light with a cubic spline, per axis; taking each old cell's light as uniform
within it (area overlap) blurs a kernel resampled by a non-integer ratio.  Measured on the
30-m H PSF given at 0.8 mas: the point-source image at 2 / 1.33 / 1 mas is within 0.07 /
0.03 / 0.02 % of its peak of the given one's; theta_E of a lenstronomy-rendered image moves
by +0.19 / -0.05 / +0.01 sigma -- the sky's sub-pixel sampling, not the kernel, sets the
limit (tests/model/test_psf_sampling.py).
"""

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from .pixels import PixelGrid
from .psf import PSF

__all__ = ["resample", "coarsest_sampling", "CELLS_PER_FWHM", "EPSF_TOL"]

CELLS_PER_FWHM = 2.5
EPSF_TOL = 0.01
# the lensed galaxy near the lens needs 3 x 3 sub-pixels whatever the PSF: on a
# lenstronomy-rendered image (theta_E = 10 mas, 4-mas pixels, 2e6 photons) theta_E from
# 2 x 2 sub-pixels is +0.19 sigma off the 5 x 5 fit, from 3 x 3 -0.05 sigma, from 4 x 4 +0.01
MIN_CELLS_PER_PIXEL = 3


def _resample_matrix(n_old, s_old, n_new, s_new):
    """``(n_new, n_old)`` real matrix taking cell integrals of width ``s_old`` (centred grid)
    to cell integrals of width ``s_new``: the cumulative light at the old cell edges (exact),
    a cubic spline through it (linear in the data, local, flux-conserving), differenced at
    the new cell edges."""
    from scipy.interpolate import CubicSpline

    e_old = (np.arange(n_old + 1) - n_old / 2.0) * s_old
    e_new = np.clip((np.arange(n_new + 1) - n_new / 2.0) * s_new, e_old[0], e_old[-1])
    cum = np.vstack([np.zeros(n_old), np.tril(np.ones((n_old, n_old)))])  # (n_old+1, n_old)
    at_new = CubicSpline(e_old, cum, axis=0, bc_type="natural")(e_new)  # (n_new+1, n_old)
    return np.diff(at_new, axis=0)


def resample(psf, scale):
    """``psf`` resampled to cells of ``scale`` [arcsec] (>= its own), flux-conserving: the
    light enclosed up to each new cell edge from a cubic spline through the exact enclosed
    light at the old edges (per axis); the new kernel odd-sized, centred, covering the old
    one and normalised to unit sum."""
    if not (np.isfinite(scale) and scale >= psf.scale):
        raise InputError(f"resampling goes to coarser cells: {scale!r} < the PSF's {psf.scale:g}\"")
    half = int(np.ceil(((psf.half + 0.5) * psf.scale / scale) - 0.5))
    n = 2 * half + 1
    R = _resample_matrix(psf.size, psf.scale, n, scale)
    k = R @ psf.kernel @ R.T
    return PSF(k, scale, psf.kind, f"{psf.name} resampled to {scale:g}\"")


def _epsf(psf, pixscale, offsets):
    """Point-source images (unit flux) at sub-pixel ``offsets`` [pixels] through ``psf``."""
    from .instrument import Instrument

    n = 2 * int(np.ceil(psf.radius / pixscale)) + 3
    inst = Instrument(PixelGrid(n, n, pixscale), psf)
    dx, dy = (jnp.asarray([o[i] * pixscale for o in offsets]) for i in (0, 1))
    return np.asarray(_point_images(inst)(dx, dy))


@lru_cache(maxsize=16)
def _point_images(inst):
    """Jitted ``(dx, dy) -> point-source images`` at each offset through ``inst`` (one program
    for all offsets, kept per instrument: op by op it was ~20 small compilations per PSF)."""
    return jax.jit(jax.vmap(inst.point_source))


def coarsest_sampling(psf, pixscale, tol=EPSF_TOL):
    """``(psf', info)``: ``psf`` at the coarsest sampling ``pixscale / k'`` that keeps it
    (module docstring), or ``psf`` itself (an effective PSF, or nothing coarser passes);
    ``info`` a JSON-able record: the rule, the samplings tried and their point-image
    differences."""
    if psf is None or psf.kind != "optical":
        return psf, None
    k = psf.oversampling(pixscale)
    rule = (f"coarsest PSF cell pixscale/k' (k' >= {MIN_CELLS_PER_PIXEL}) whose point-source image is within "
            f"{tol:.0%} of the peak of the given sampling's and which keeps >= {CELLS_PER_FWHM:g} cells per FWHM")
    info = {"given_scale": psf.scale, "given_k": k, "rule": rule, "tried": []}
    if k <= MIN_CELLS_PER_PIXEL:
        info["scale"], info["k"] = psf.scale, k
        return psf, info
    offsets = [(a, b) for a in (0.0, 0.25, 0.5) for b in (0.0, 0.3)]
    ref = _epsf(psf, pixscale, offsets)
    fwhm = psf.fwhm()
    for kk in range(MIN_CELLS_PER_PIXEL, k):
        cell = pixscale / kk
        if fwhm / cell < CELLS_PER_FWHM:
            info["tried"].append({"k": kk, "scale": cell, "cells_per_fwhm": fwhm / cell})
            continue
        cand = resample(psf, cell)
        img = _epsf(cand, pixscale, offsets)
        h = min(img.shape[-1], ref.shape[-1])
        a = (img.shape[-1] - h) // 2
        b = (ref.shape[-1] - h) // 2
        diff = float(np.max(np.abs(img[..., a:a + h, a:a + h] - ref[..., b:b + h, b:b + h])) / ref.max())
        info["tried"].append({"k": kk, "scale": cell, "cells_per_fwhm": fwhm / cell, "epsf_max_diff": diff})
        if diff <= tol:
            info["scale"], info["k"] = cell, kk
            return cand, info
    info["scale"], info["k"] = psf.scale, k
    return psf, info
