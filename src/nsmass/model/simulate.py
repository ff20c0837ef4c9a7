"""Simulated observations in the set-up of Tian & Mao (2012), Sect. 3.

Noise model (the paper's): each pixel's raw count ``n_ij ~ Poisson(mu_gal,ij + sky)``;
the analysed image is sky-subtracted, ``d_ij = n_ij - sky``, and its variance is
taken as the raw count ``sigma_ij^2 = n_ij`` ("the noise is sqrt(d_ij)" with d the raw
counts, sky included).  ``variance="model"`` instead returns the exact Poisson
variance ``mu_gal + sky`` (useful for tests and for the readings compared in the README).

Photon normalisation: ``photons`` is the number of galaxy photons inside the field of
the *unlensed* galaxy; the lensed image uses the same scale (lensing conserves surface
brightness, so the lensed field holds slightly more or fewer photons).  The sky is flat
with ``sky_ratio * photons`` photons in the field.
"""

from dataclasses import asdict, dataclass, field, fields, is_dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from ..memory import require_memory

from .core.lens import deflect
from .core.poisson import poisson
from .core.profiles import de_vaucouleurs_core, sersic
from .pixels import PixelGrid, validate_lens

__all__ = ["SourceProfile", "SimulationConfig", "lensed_brightness", "mean_counts", "simulate", "Observation"]


@dataclass(frozen=True)
class SourceProfile:
    """Analytic unlensed source.  ``kind``: ``"devauc_core"`` (paper eq. 10) or
    ``"sersic"``.  Sizes in arcsec; centre (cx, cy) in arcsec from the central pixel."""

    kind: str = "devauc_core"
    r_e: float = 1.0
    r_c: float = 0.008
    n: float = 4.0
    q: float = 1.0
    pa: float = 0.0
    cx: float = 0.0
    cy: float = 0.0

    def __post_init__(self):
        if self.kind not in ("devauc_core", "sersic"):
            raise InputError(f"unknown source profile {self.kind!r}: use 'devauc_core' or 'sersic'")
        if not self.r_e > 0:
            raise InputError(f"effective radius R_e must be > 0 arcsec, got {self.r_e}")
        if self.r_c < 0:
            raise InputError(f"core radius R_c must be >= 0 arcsec, got {self.r_c}")
        if self.kind == "sersic" and not (self.n > 0 and 0 < self.q <= 1):
            raise InputError(f"Sersic needs n > 0 and 0 < q <= 1, got n={self.n}, q={self.q}")

    def __call__(self, px, py):
        x, y = px - self.cx, py - self.cy
        if self.kind == "devauc_core":
            return de_vaucouleurs_core(x, y, self.r_e, self.r_c)
        return sersic(x, y, self.r_e, self.n, self.r_c, self.q, self.pa)


@dataclass(frozen=True)
class SimulationConfig:
    """Everything that defines a simulated observation (paper defaults)."""

    theta_e: float = 0.005  # arcsec
    lens_pix: tuple = (2.5, -2.5)  # pixels from the central pixel (x, y)
    grid: PixelGrid = field(default_factory=PixelGrid)
    source: SourceProfile = field(default_factory=SourceProfile)
    photons: float = 3.5e6  # galaxy photons in the field (unlensed)
    sky_ratio: float = 12.5  # sky photons / galaxy photons in the field
    supersample: int = 1
    lens_flux: float = 0.0  # photons from the lens itself (a point source at the lens)

    def __post_init__(self):
        if not (np.isfinite(self.theta_e) and self.theta_e > 0):
            raise InputError(f"theta_E must be > 0 arcsec, got {self.theta_e}")
        if not (np.isfinite(self.photons) and self.photons > 0):
            raise InputError(f"photons must be finite and > 0, got {self.photons}")
        if not (np.isfinite(self.sky_ratio) and self.sky_ratio >= 0):
            raise InputError(f"sky ratio must be finite and >= 0, got {self.sky_ratio}")
        if not (np.isfinite(self.lens_flux) and self.lens_flux >= 0):
            raise InputError(f"lens flux must be finite and >= 0 photons, got {self.lens_flux}")
        if int(self.supersample) != self.supersample or self.supersample < 1:
            raise InputError(f"supersample must be an integer >= 1, got {self.supersample}")
        # the fit refuses a lens on a pixel centre (singular deflection): never write such a file.
        # A lens off the frame is allowed: one epoch of several, in which the pulsar has left
        # the field (the CLI asks for --lens-off-frame to guard against a typo)
        validate_lens(self.grid, self.lens_pix, inside=False)

    def memory_bytes(self):
        """Peak bytes of :func:`mean_counts`: ~12 float64 arrays over the sub-pixels."""
        return 12 * 8 * self.grid.npix * int(self.supersample) ** 2

    @property
    def lens_arcsec(self):
        return self.grid.pix_to_arcsec(*self.lens_pix)

    @property
    def sky_per_pixel(self):
        return self.sky_ratio * self.photons / self.grid.npix

    def to_dict(self):
        d = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if hasattr(v, "identity"):  # an image source: its identity, not its pixels
                d[f.name] = v.identity()
            else:
                d[f.name] = asdict(v) if is_dataclass(v) else v
        d["lens_pix"] = list(self.lens_pix)
        return d


def lensed_brightness(x, y, source, zx, zy, theta_e):
    """Lensed surface brightness (source units) at image-plane points; 0 on the lens."""
    px, py, at_lens = deflect(x, y, zx, zy, theta_e * theta_e)
    return jnp.where(at_lens, 0.0, source(px, py))


def _psf_at(psf, pixscale, s):
    """The simulator's own PSF at its sub-pixel scale ``pixscale / s``: a preset (a callable
    ``scale -> PSF``) is rendered there; a sampled PSF must already be at that scale."""
    from .psf import PSF

    if not isinstance(psf, PSF):
        return psf(pixscale / s)
    k = psf.oversampling(pixscale)
    if psf.kind != "optical" or k != s:
        raise InputError(f"the simulator convolves with the optical PSF at its own sub-pixel scale: give a PSF "
                         f"sampled at pixscale/{s} or a preset (this one is {psf.kind}, pixscale/{k})")
    return psf


def _observed_counts(config, theta_e, psf):
    """Independent route to a telescope image (not the fit's operator): ray tracing on
    ``supersample^2`` sub-pixels of a field padded by the PSF radius, scipy FFT convolution
    with the optical PSF at that scale, then summation over each pixel."""
    from scipy.signal import fftconvolve

    g, s = config.grid, int(config.supersample)
    kernel = _psf_at(psf, g.pixscale, s)
    pad = int(np.ceil(kernel.radius / g.pixscale)) + 1
    big = PixelGrid(g.nx + 2 * pad, g.ny + 2 * pad, g.pixscale)
    require_memory(12 * 8 * big.npix * s * s + 8 * 4 * big.npix * s * s, f"a {big.nx}x{big.ny}-pixel simulation "
                   f"with {s}^2 sub-pixels and a PSF", "lower --npix or --supersample")
    x, y = big.coordinates(s)  # (ny, nx, s*s) sub-pixel centres
    zx, zy = config.lens_arcsec
    lensed = np.asarray(lensed_brightness(jnp.asarray(x), jnp.asarray(y), config.source, zx, zy, theta_e))
    # (ny, nx, s*s) -> the sub-pixel image (ny*s, nx*s)
    img = lensed.reshape(big.ny, big.nx, s, s).transpose(0, 2, 1, 3).reshape(big.ny * s, big.nx * s)
    img = fftconvolve(img, kernel.kernel, mode="same")
    img = img.reshape(big.ny, s, big.nx, s).mean(axis=(1, 3))[pad:-pad, pad:-pad]
    return img


def _sub_index(x0, first_centre, step):
    """Continuous index of ``x0`` on a grid of centres ``first_centre + i step``."""
    return (x0 - first_centre) / step


def _point_counts(config, psf):
    """Independent image of a unit-flux point source at the lens: without a PSF, all of
    it in the pixel that holds it (split over pixels sharing an edge it lies on); with
    one, deposited bilinearly on the simulator's sub-pixel grid (padded by the PSF
    radius), scipy-FFT-convolved with the optical PSF there, summed over each pixel."""
    from scipy.signal import fftconvolve

    g = config.grid
    zx, zy = config.lens_arcsec
    xs, ys = g.axes()
    if psf is None:
        def box(x0, c):
            d = np.abs(c - x0) - 0.5 * g.pixscale
            return np.where(np.abs(d) <= 1e-9 * g.pixscale, 0.5, (d < 0).astype(float))
        return np.outer(box(zy, ys), box(zx, xs))
    s = int(config.supersample)
    kernel = _psf_at(psf, g.pixscale, s)
    pad = int(np.ceil(kernel.radius / g.pixscale)) + 1
    n_x, n_y = (g.nx + 2 * pad) * s, (g.ny + 2 * pad) * s
    step = g.pixscale / s
    fx = _sub_index(zx, xs[0] - (pad + 0.5) * g.pixscale + 0.5 * step, step)
    fy = _sub_index(zy, ys[0] - (pad + 0.5) * g.pixscale + 0.5 * step, step)
    i, j = int(np.floor(fx)), int(np.floor(fy))
    tx, ty = fx - i, fy - j
    img = np.zeros((n_y, n_x))
    for dj, wy in ((0, 1 - ty), (1, ty)):
        for di, wx in ((0, 1 - tx), (1, tx)):
            img[j + dj, i + di] += wx * wy
    img = fftconvolve(img, kernel.kernel, mode="same")
    img = img.reshape(n_y // s, s, n_x // s, s).sum(axis=(1, 3))
    return img[pad:-pad, pad:-pad]


def mean_counts(config, theta_e=None, psf=None):
    """Noise-free expected counts per pixel ``(ny, nx)``: the lensed galaxy plus
    ``config.lens_flux`` photons of the lens's own light (sky not included).

    ``psf``: None (no PSF; ``config.supersample`` sub-pixels averaged per pixel), or an
    optical :class:`~nsmass.model.psf.PSF` / a preset ``scale -> PSF``: the image is then
    made by :func:`_observed_counts`, a route that shares none of the fit's operator code.
    """
    theta_e = config.theta_e if theta_e is None else theta_e
    g = config.grid
    require_memory(config.memory_bytes(), f"a {g.nx}x{g.ny}-pixel simulation with {config.supersample}^2 sub-pixels",
                   "lower --npix or --supersample")
    x, y = g.coordinates(config.supersample)
    zx, zy = config.lens_arcsec
    unlensed = config.source(jnp.asarray(x), jnp.asarray(y))
    if config.supersample > 1:
        unlensed = unlensed.mean(-1)
    light = 0.0 if config.lens_flux == 0 else config.lens_flux * jnp.asarray(_point_counts(config, psf))
    if psf is not None:
        return jnp.asarray(_observed_counts(config, theta_e, psf)) * (config.photons / jnp.sum(unlensed)) + light
    lensed = lensed_brightness(jnp.asarray(x), jnp.asarray(y), config.source, zx, zy, theta_e)
    if config.supersample > 1:
        lensed = lensed.mean(-1)
    return lensed * (config.photons / jnp.sum(unlensed)) + light


class Observation(dict):
    """``image`` (sky-subtracted counts), ``variance`` (counts^2), ``raw``, ``model``
    (noise-free galaxy counts), ``sky`` (per pixel) and ``config``."""

    __getattr__ = dict.__getitem__


def simulate(config, key, variance="data", mu=None, psf=None):
    """One noisy observation.  ``key``: a ``jax.random`` key or an int seed.

    ``variance="data"``: sigma^2 = raw counts (the paper); ``"model"``: mu + sky.
    ``mu``: precomputed :func:`mean_counts` (saves recomputing it in campaigns).
    ``psf``: see :func:`mean_counts`.
    """
    if isinstance(key, (int, np.integer)):
        key = jax.random.PRNGKey(int(key))
    mu = mean_counts(config, psf=psf) if mu is None else mu
    sky = config.sky_per_pixel
    raw = poisson(key, mu + sky)  # float64 rejection test (jax.random.poisson's is float32)
    if variance == "data":
        var = raw
    elif variance == "model":
        var = mu + sky
    else:
        raise InputError(f"variance must be 'data' or 'model', got {variance!r}")
    return Observation(image=raw - sky, variance=var, raw=raw, model=mu, sky=sky, config=config)
