"""Priors of the Bayesian lens model: distance, lens position, Einstein radius or mass, sky.

Each prior is a small frozen dataclass that validates itself on construction (so a
zero width, a negative distance or a lens outside the field fails before any sampling
with a message naming the problem) and knows how to draw its numpyro sites.  The
physics modules never import numpyro; these do, because they *are* the probabilistic
model.

Site names (contracts of the NetCDF posterior): ``theta_e`` [arcsec], ``mass`` [Msun],
``distance`` [pc] (plus ``parallax`` [mas] for a parallax prior), ``lens_x``,
``lens_y`` [pixels from the central pixel], ``sky`` [counts per pixel], ``coef``.
"""

import warnings
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from ..errors import InputError
from ..units import THETA_E_1MSUN_1PC
from .pixels import validate_lens

__all__ = [
    "DistancePrior",
    "LensPrior",
    "StrengthPrior",
    "SkyPrior",
    "mass_from_theta_e_jax",
    "theta_e_from_mass_jax",
]

DISTANCE_KINDS = ("parallax", "gaussian", "lognormal")


def _finite_positive(value, what):
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise InputError(f"{what} must be finite and > 0, got {value!r}")
    return v


def _dist_factor(d_l, d_s):
    return 1.0 / d_l if d_s is None else (d_s - d_l) / (d_l * d_s)


def mass_from_theta_e_jax(theta_e, d_l, d_s=None):
    """JAX twin of :func:`nsmass.units.mass_from_theta_e` (same astropy constant), for
    deterministic sites inside jitted code: ``M = (theta_E / 0.0902")^2 / f(D_L, D_S)``."""
    return (theta_e / THETA_E_1MSUN_1PC) ** 2 / _dist_factor(d_l, d_s)


def theta_e_from_mass_jax(mass, d_l, d_s=None):
    return THETA_E_1MSUN_1PC * jnp.sqrt(mass * _dist_factor(d_l, d_s))


@dataclass(frozen=True)
class DistancePrior:
    """Prior on the lens distance D_L.

    * ``parallax``: ``value`` +- ``error`` in mas, Gaussian in parallax truncated to
      ``parallax > 0``; ``distance = 1000 / parallax`` pc.
    * ``gaussian``: ``value`` +- ``error`` pc, truncated to ``D > 0``.
    * ``lognormal``: median ``value`` pc and fractional error ``error`` (the sd of
      ``ln D``), the usual form of a DM-based distance (e.g. YMW16 "20 %").
    """

    kind: str
    value: float
    error: float

    def __post_init__(self):
        if self.kind not in DISTANCE_KINDS:
            raise InputError(f"distance prior kind must be one of {DISTANCE_KINDS}, got {self.kind!r}")
        unit = {"parallax": "mas", "gaussian": "pc", "lognormal": "pc"}[self.kind]
        what = "parallax" if self.kind == "parallax" else "distance"
        v = float(self.value)
        if not np.isfinite(v) or v <= 0:
            hint = " (a non-positive parallax gives no distance: use a DM-based distance prior)" if self.kind == "parallax" else ""
            raise InputError(f"{what} must be finite and > 0 {unit}, got {self.value!r}{hint}")
        err_what = "fractional distance error" if self.kind == "lognormal" else f"{what} error"
        _finite_positive(self.error, f"{err_what} ({'' if self.kind == 'lognormal' else unit})".replace(" ()", ""))
        rel = self.error if self.kind == "lognormal" else self.error / v
        if rel > 0.5:
            warnings.warn(
                f"the {self.kind} distance prior is very wide (relative error {rel:.0%}): the mass posterior will be "
                "dominated by it" + (" and 1/parallax is strongly skewed" if self.kind == "parallax" else ""),
                stacklevel=2,
            )

    @classmethod
    def parallax(cls, value_mas, error_mas):
        return cls("parallax", value_mas, error_mas)

    @classmethod
    def gaussian(cls, value_pc, error_pc):
        return cls("gaussian", value_pc, error_pc)

    @classmethod
    def lognormal(cls, median_pc, fractional_error):
        return cls("lognormal", median_pc, fractional_error)

    @property
    def median_pc(self):
        return 1000.0 / self.value if self.kind == "parallax" else float(self.value)

    def sample(self):
        """Draw the numpyro site(s); returns D_L in pc."""
        if self.kind == "parallax":
            plx = numpyro.sample("parallax", dist.TruncatedNormal(self.value, self.error, low=0.0))
            return numpyro.deterministic("distance", 1000.0 / plx)
        if self.kind == "gaussian":
            return numpyro.sample("distance", dist.TruncatedNormal(self.value, self.error, low=0.0))
        return numpyro.sample("distance", dist.LogNormal(np.log(self.value), self.error))

    def to_dict(self):
        return {"kind": self.kind, "value": float(self.value), "error": float(self.error)}


@dataclass(frozen=True)
class LensPrior:
    """Gaussian astrometric prior on the lens position, in pixels from the central pixel
    (the CLI's convention).  ``sigma_pix = 0`` fixes the lens (the paper's assumption)."""

    x: float
    y: float
    sigma_pix: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.x) and np.isfinite(self.y)):
            raise InputError(f"lens prior centre must be finite, got ({self.x}, {self.y}) pixels")
        if not (np.isfinite(self.sigma_pix) and self.sigma_pix >= 0):
            raise InputError(f"lens position error must be finite and >= 0 pixels, got {self.sigma_pix!r}")

    @classmethod
    def from_arcsec(cls, x_pix, y_pix, sigma_arcsec, pixscale):
        """Centre in pixels, error in arcsec (e.g. 0.001" from pulsar timing)."""
        return cls(x_pix, y_pix, _finite_positive(sigma_arcsec, "lens position error (arcsec)") / pixscale)

    @property
    def fixed(self):
        return self.sigma_pix == 0

    def validate(self, grid, inside=True):
        """Centre inside the field (else :class:`InputError`; ``inside=False``: one frame of
        several, in which the lens may lie off the field); a fixed lens must not sit on a
        pixel centre, where the point-mass deflection is singular."""
        if not inside and not grid.contains(self.x, self.y):
            validate_lens(grid, (self.x, self.y), inside=False)
            return self
        if self.fixed:
            validate_lens(grid, (self.x, self.y))
        elif not grid.contains(self.x, self.y):
            validate_lens(grid, (self.x, self.y))  # raises the outside-the-field message
        elif self.sigma_pix > 0.25 * max(grid.nx, grid.ny):
            warnings.warn(
                f"the lens position prior (sigma {self.sigma_pix:g} pixels) is wider than a quarter of the "
                f"{grid.nx}x{grid.ny} field: the lens may wander off the galaxy", stacklevel=2)
        return self

    def sample(self):
        if self.fixed:
            return numpyro.deterministic("lens_x", jnp.asarray(float(self.x))), numpyro.deterministic(
                "lens_y", jnp.asarray(float(self.y))
            )
        return (
            numpyro.sample("lens_x", dist.Normal(self.x, self.sigma_pix)),
            numpyro.sample("lens_y", dist.Normal(self.y, self.sigma_pix)),
        )

    def to_dict(self):
        return {"x_pix": float(self.x), "y_pix": float(self.y), "sigma_pix": float(self.sigma_pix)}


STRENGTH_KINDS = ("theta_e", "mass")


@dataclass(frozen=True)
class StrengthPrior:
    """How the lens strength is parametrised.

    * ``param="theta_e"``: ``theta_e ~ Uniform(lo, hi)`` arcsec (``shape="uniform"``,
      the default: the posterior is then the likelihood, comparable with the curvature
      error) or log-uniform; ``mass`` is derived when a distance prior is given.
    * ``param="mass"``: ``mass ~ LogUniform(lo, hi)`` Msun (or uniform) and ``theta_e``
      is derived from mass and distance (a distance prior is then required).
    """

    param: str = "theta_e"
    lo: float = 0.0
    hi: float = 0.02
    shape: str = "uniform"

    def __post_init__(self):
        if self.param not in STRENGTH_KINDS:
            raise InputError(f"lens strength parameter must be one of {STRENGTH_KINDS}, got {self.param!r}")
        if self.shape not in ("uniform", "loguniform"):
            raise InputError(f"strength prior shape must be 'uniform' or 'loguniform', got {self.shape!r}")
        unit = "arcsec" if self.param == "theta_e" else "Msun"
        if not (np.isfinite(self.lo) and np.isfinite(self.hi) and 0 <= self.lo < self.hi):
            raise InputError(f"{self.param} prior needs 0 <= lo < hi ({unit}), got [{self.lo}, {self.hi}]")
        if self.shape == "loguniform" and self.lo <= 0:
            raise InputError(f"a log-uniform {self.param} prior needs lo > 0 {unit}, got {self.lo}")

    @classmethod
    def mass(cls, lo=0.01, hi=10.0, shape="loguniform"):
        return cls("mass", lo, hi, shape)

    def distribution(self):
        if self.shape == "uniform":
            return dist.Uniform(self.lo, self.hi)
        return dist.LogUniform(self.lo, self.hi)

    def to_dict(self):
        return {"param": self.param, "lo": float(self.lo), "hi": float(self.hi), "shape": self.shape}


@dataclass(frozen=True)
class SkyPrior:
    """Unknown flat sky [counts per pixel]: Gaussian ``mean +- sd`` truncated at 0."""

    mean: float
    sd: float

    def __post_init__(self):
        if not (np.isfinite(self.mean) and self.mean >= 0):
            raise InputError(f"sky prior mean must be finite and >= 0 counts per pixel, got {self.mean!r}")
        _finite_positive(self.sd, "sky prior sd (counts per pixel)")

    def sample(self):
        return numpyro.sample("sky", dist.TruncatedNormal(self.mean, self.sd, low=0.0))

    def to_dict(self):
        return {"mean": float(self.mean), "sd": float(self.sd)}
