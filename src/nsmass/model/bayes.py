"""The NumPyro generative model of one lensed-galaxy image.

``lens_model(spec, data=None)`` both simulates (``data=None``: draws coefficients,
lens strength, position, distance and sky from their priors and a Poisson image) and
conditions (``data`` = the raw counts, image + sky, shape ``(ny, nx)``)::

    coef     ~ Normal(0, coef_sigma)                 K shapelet coefficients [count arcsec]
               (or, with coef_hyperprior, Normal(0, amplitude (1+n1+n2)^-decay) with
               source_log_amplitude, source_decay ~ Uniform: the order law's hyperparameters)
    theta_e  ~ StrengthPrior  (or mass ~ ..., theta_e derived)
    distance ~ DistancePrior  (optional; mass = deterministic)
    lens_x, lens_y ~ Normal(prior centre, sigma)     pixels from the central pixel
    sky      = known, or ~ SkyPrior                  counts per pixel
    lens_flux ~ Normal(0, lens_flux_sigma)            optional: the lens's own light [photons]
    model_image = O[lensed_image(coef; theta_e, lens)] (+ lens_flux x PSF at the lens)
                                                     deterministic, counts per pixel; O = the
                                                     instrument (PSF + pixel response) if any
    counts   ~ Poisson(model_image + sky)            (or Normal with a variance map)

The coefficient prior ``Normal(0, coef_sigma)`` is the Gaussian prior
``Lambda = diag(1/coef_sigma^2)`` of :mod:`nsmass.inference.marginal`, so the collapsed
model and the analytic marginal use exactly the same prior.  A Poisson rate can only be
negative where the shapelet model dips below ``-sky``; it is floored at
:data:`RATE_FLOOR` there (such a model is rejected by the data anyway).
"""

import math
from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from ..errors import InputError
from .core.poisson import poisson
from .image import telescope_image
from .pixels import PixelGrid
from .priors import DistancePrior, LensPrior, SkyPrior, StrengthPrior, mass_from_theta_e_jax, theta_e_from_mass_jax
from .shapelets import ShapeletBasis

__all__ = ["LensModelSpec", "lens_model", "sample_lens_parameters", "sample_strength", "frame_image", "observe",
           "sample_coefficients", "initial_coefficients", "HYPER_SITES", "default_coef_sigma", "RATE_FLOOR"]

RATE_FLOOR = 1e-6  # counts per pixel
LIKELIHOODS = ("poisson", "gaussian")


def default_coef_sigma(image, pixscale):
    """A weakly informative coefficient prior width [count arcsec]: the L2 norm of the
    image, ``sqrt(sum d^2) * pixscale``.  Shapelets are orthonormal, so no coefficient
    of the true galaxy can exceed the norm of its (noise-free) image; the data's norm is
    larger still (noise adds), so the prior never binds on a coefficient the data measure."""
    d = np.asarray(image, float)
    d = d[np.isfinite(d)]
    s = float(np.sqrt(np.sum(d * d)) * pixscale)
    if not s > 0:
        raise InputError("cannot set a coefficient prior from an all-zero image: give coef_sigma explicitly")
    return s


@dataclass(frozen=True, eq=False)
class LensModelSpec:
    """Everything the model needs besides the data.  Validated on construction."""

    grid: PixelGrid
    basis: ShapeletBasis
    coef_sigma: object  # scalar or (K,) array, count arcsec
    lens: LensPrior
    strength: StrengthPrior = field(default_factory=StrengthPrior)
    distance: DistancePrior = None
    source_distance_pc: float = None
    sky: object = 0.0  # float (known) or SkyPrior
    likelihood: str = "poisson"
    variance: np.ndarray = None  # (ny, nx), for likelihood="gaussian"
    mask: np.ndarray = None  # (ny, nx), True = bad pixel
    keep_image: bool = True  # record the model image as a deterministic site
    # the telescope: an Instrument (PSF + pixel response) the lensed galaxy goes through,
    # and the lens's own light ("point": lens_flux ~ Normal(0, lens_flux_sigma) photons)
    instrument: object = None
    lens_light: str = None
    lens_flux_sigma: float = None
    # one frame of several (nsmass.model.frames): the lens may lie off this frame
    lens_off_frame: bool = False
    # the order law's hyperparameters sampled (an OrderHyperprior; the full model only):
    # coef ~ Normal(0, amplitude (1+n)^-decay), coef_sigma then the widths at its start
    coef_hyperprior: object = None

    def __post_init__(self):
        if not isinstance(self.basis, ShapeletBasis):
            raise InputError("basis must be a nsmass.model.ShapeletBasis")
        s = np.asarray(self.coef_sigma, float)
        if s.shape not in ((), (self.basis.size,)) or not np.all(np.isfinite(s) & (s > 0)):
            raise InputError(f"coefficient prior sigma must be finite and > 0 (scalar or {self.basis.size} values)")
        self.lens.validate(self.grid, inside=not self.lens_off_frame)
        if self.strength.param == "mass" and self.distance is None:
            raise InputError("the mass parametrisation needs a distance prior (theta_E is derived from M and D_L)")
        if self.source_distance_pc is not None:
            d_s = float(self.source_distance_pc)
            if self.distance is None:
                raise InputError("a source distance only matters with a lens distance prior")
            if not (np.isfinite(d_s) and d_s > 0):
                raise InputError(f"source distance must be finite and > 0 pc, got {self.source_distance_pc!r}")
            if d_s <= 2 * self.distance.median_pc:
                raise InputError(
                    f"source distance {d_s:g} pc is not well behind the lens (median D_L {self.distance.median_pc:g} pc): "
                    "the prior would put the lens behind the source")
        if isinstance(self.sky, SkyPrior):
            pass
        elif not (np.isfinite(float(self.sky)) and float(self.sky) >= 0):
            raise InputError(f"known sky must be finite and >= 0 counts per pixel, got {self.sky!r}")
        if self.likelihood not in LIKELIHOODS:
            raise InputError(f"likelihood must be one of {LIKELIHOODS}, got {self.likelihood!r}")
        if self.likelihood == "gaussian":
            if self.variance is None:
                raise InputError("a Gaussian likelihood needs a variance map")
            v = np.asarray(self.variance, float)
            good = np.ones(v.shape, bool) if self.mask is None else ~np.asarray(self.mask, bool)
            if v.shape != self.grid.shape or not np.all(np.isfinite(v[good]) & (v[good] > 0)):
                raise InputError("VARIANCE must match the grid and be finite and > 0 on unmasked pixels")
        if self.instrument is not None:
            from .instrument import Instrument

            if not isinstance(self.instrument, Instrument) or self.instrument.grid != self.grid:
                raise InputError("instrument must be a nsmass.model.instrument.Instrument on the model's grid")
        if self.lens_light not in (None, "point"):
            raise InputError(f"lens light must be None or 'point', got {self.lens_light!r}")
        if self.lens_light is not None:
            f = self.lens_flux_sigma
            if f is None or not (np.isfinite(f) and f > 0):
                raise InputError(f"lens light needs a prior width lens_flux_sigma > 0 photons, got {f!r}")
        if self.coef_hyperprior is not None:
            from .source_prior import OrderHyperprior

            if not isinstance(self.coef_hyperprior, OrderHyperprior):
                raise InputError("coef_hyperprior must be a nsmass.model.source_prior.OrderHyperprior")
        if self.mask is not None and np.asarray(self.mask).shape != self.grid.shape:
            raise InputError(f"MASK shape {np.asarray(self.mask).shape} does not match the grid {self.grid.shape}")

    @classmethod
    def from_exposure(cls, exposure, basis, coef_sigma, lens, strength=None, distance=None, *, sky=None,
                      source_distance_pc=None, likelihood="poisson", lens_light=None, lens_flux_sigma=None,
                      supersample=None):
        """The model of one :class:`~nsmass.observation.exposure.Exposure`: its grid, variance, mask and
        instrument (the exposure's PSF + pixel response) come with it.  ``sky``: a known
        level or a :class:`SkyPrior` (default: the exposure's own ``sky``, else 0)."""
        if sky is None:
            sky = 0.0 if exposure.sky is None else float(exposure.sky)
        mask = exposure.mask if np.any(exposure.mask) else None
        return cls(exposure.grid, basis, coef_sigma, lens, StrengthPrior() if strength is None else strength,
                   distance, source_distance_pc, sky, likelihood=likelihood, variance=exposure.variance, mask=mask,
                   instrument=exposure.instrument(supersample), lens_light=lens_light,
                   lens_flux_sigma=lens_flux_sigma)

    @property
    def sky_known(self):
        return not isinstance(self.sky, SkyPrior)

    def replace(self, **changes):
        from dataclasses import replace

        return replace(self, **changes)

    def to_dict(self):
        """JSON-able description (goes into the NetCDF attributes)."""
        return {
            "grid": {"nx": self.grid.nx, "ny": self.grid.ny, "pixscale": self.grid.pixscale},
            "basis": {"beta": self.basis.beta, "n_max": self.basis.n_max, "kind": self.basis.kind,
                      "cx": self.basis.cx, "cy": self.basis.cy},
            "coef_sigma": np.asarray(self.coef_sigma, float).tolist(),
            "lens": self.lens.to_dict(),
            "strength": self.strength.to_dict(),
            "distance": None if self.distance is None else self.distance.to_dict(),
            "source_distance_pc": self.source_distance_pc,
            "sky": float(self.sky) if self.sky_known else self.sky.to_dict(),
            "likelihood": self.likelihood,
            "masked_pixels": 0 if self.mask is None else int(np.asarray(self.mask, bool).sum()),
            "psf": None if self.instrument is None or self.instrument.psf is None else self.instrument.psf.name,
            "supersample": None if self.instrument is None else self.instrument.supersample,
            "lens_light": self.lens_light,
            "lens_flux_sigma": self.lens_flux_sigma,
            "coef_hyperprior": None if self.coef_hyperprior is None else self.coef_hyperprior.to_dict(),
        }


def sample_strength(spec):
    """``theta_e`` [arcsec] from the strength (and distance) prior; records ``mass`` and
    ``distance`` with a distance prior."""
    d_s = spec.source_distance_pc
    if spec.strength.param == "theta_e":
        theta_e = numpyro.sample("theta_e", spec.strength.distribution())
        if spec.distance is not None:
            d_l = spec.distance.sample()
            numpyro.deterministic("mass", mass_from_theta_e_jax(theta_e, d_l, d_s))
        return theta_e
    mass = numpyro.sample("mass", spec.strength.distribution())
    d_l = spec.distance.sample()
    return numpyro.deterministic("theta_e", theta_e_from_mass_jax(mass, d_l, d_s))


def sample_lens_parameters(spec):
    """The non-linear sites (shared by the full and the collapsed model).

    Returns ``theta_e`` [arcsec], ``zx``, ``zy`` [arcsec] and ``sky`` [counts/pixel];
    records ``mass``/``distance`` (with a distance prior) and ``lens_x``/``lens_y``.
    """
    theta_e = sample_strength(spec)
    lens_x, lens_y = spec.lens.sample()
    sky = spec.sky.sample() if not spec.sky_known else float(spec.sky)
    ps = spec.grid.pixscale
    return theta_e, lens_x * ps, lens_y * ps, sky


def _good(spec):
    return None if spec.mask is None else jnp.asarray(~np.asarray(spec.mask, bool))


def frame_image(spec, coef, zx, zy, theta_e, flux=None, source_shift=(0.0, 0.0)):
    """The model image of one frame [counts/pixel]: the lensed shapelets through the frame's
    instrument (pixel centres without one), plus ``flux`` x the PSF at the lens
    (:func:`~nsmass.model.image.telescope_image`).
    ``source_shift`` [arcsec]: the galaxy moved from the basis centre (a registration offset)."""
    return telescope_image(spec.grid, spec.basis, coef, zx, zy, theta_e, spec.instrument, flux, source_shift)


class Poisson(dist.Poisson):
    """numpyro's Poisson (its log-pmf) drawing with :func:`nsmass.model.core.poisson.poisson`
    (``jax.random.poisson``, which numpyro's uses, evaluates its rejection test in float32 and
    is measurably not Poisson above ~2e4 counts)."""

    def sample(self, key, sample_shape=()):
        return poisson(key, jnp.broadcast_to(self.rate, sample_shape + self.batch_shape))


def observe(spec, mu, sky, data, name="counts"):
    """The counts site of one frame: Poisson(mu + sky) (or Normal with the variance map),
    masked pixels excluded."""
    if spec.likelihood == "poisson":
        obs_dist = Poisson(jnp.maximum(mu + sky, RATE_FLOOR))
    else:
        obs_dist = dist.Normal(mu + sky, jnp.sqrt(jnp.asarray(spec.variance, float)))
    good = _good(spec)
    if good is not None:
        obs_dist = obs_dist.mask(good)
        if data is not None:
            data = jnp.where(good, jnp.asarray(data, float), 0.0)
    return numpyro.sample(name, obs_dist.to_event(2), obs=None if data is None else jnp.asarray(data, float))


def sample_coefficients(spec):
    """The shapelet coefficients (K,) [count arcsec]: ``coef ~ Normal(0, coef_sigma)``, or with
    ``coef_hyperprior`` ``Normal(0, amplitude (1+n1+n2)^-decay)`` with the order law's
    hyperparameters sampled (sites ``source_log_amplitude``, ``source_decay``)."""
    h = spec.coef_hyperprior
    if h is None:
        sigma = jnp.broadcast_to(jnp.asarray(spec.coef_sigma, float), (spec.basis.size,))
    else:
        (alo, ahi), (dlo, dhi) = h.amplitude_bounds, h.decay_bounds
        u = numpyro.sample("source_log_amplitude", dist.Uniform(math.log(alo), math.log(ahi)))
        decay = numpyro.sample("source_decay", dist.Uniform(float(dlo), float(dhi)))
        sigma = jnp.exp(u - decay * jnp.asarray(h.log1n(spec.basis)))
    return numpyro.sample("coef", dist.Normal(0.0, sigma).to_event(1))


HYPER_SITES = ("source_log_amplitude", "source_decay")


def initial_coefficients(spec, coef):
    """The coefficients' (and sampled hyperparameters') starting values: a dict."""
    h = spec.coef_hyperprior
    if h is None:
        return {"coef": coef}
    u, decay = h.interior_start()
    return {"coef": coef, "source_log_amplitude": u, "source_decay": decay}


def lens_model(spec, data=None):
    """NumPyro model; ``data``: raw counts (image + sky) ``(ny, nx)`` or None to simulate."""
    coef = sample_coefficients(spec)
    theta_e, zx, zy, sky = sample_lens_parameters(spec)
    flux = None
    if spec.lens_light is not None:
        flux = numpyro.sample("lens_flux", dist.Normal(0.0, float(spec.lens_flux_sigma)))
    mu = frame_image(spec, coef, zx, zy, theta_e, flux)
    if spec.keep_image:
        numpyro.deterministic("model_image", mu)
    return observe(spec, mu, sky, data)
