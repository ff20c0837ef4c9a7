"""A Gaussian prior on the shapelet coefficients whose width follows a law in the order.

Real galaxies hold structure at every scale, so a truncated, flat-prior basis puts what
it cannot hold into the lens (θ_E then moves with ``n_max``).  A proper prior turns the
basis into a Gaussian random field: coefficient ``k`` of order ``n = n1 + n2`` is
``N(0, sigma_n^2)`` with::

    sigma_n = amplitude * (1 + n)^(-decay)

``amplitude`` [count arcsec, the coefficients' unit] sets the overall brightness scale,
``decay`` how fast power falls towards small scales (0: white; ~1-1.5 measured on the
HST galaxies of ``../shared``).  Both are hyperparameters chosen by the evidence
(:mod:`nsmass.inference.source`), so the data decide how much structure the source may
have; with the prior proper, evidences of different ``beta`` and ``n_max`` compare
directly.  Pure numpy: the widths are fixed numbers inside any jitted likelihood.

:class:`OrderHyperprior` makes the two hyperparameters random variables, which the full
NumPyro model samples (``ln amplitude`` and ``decay`` uniform within bounds) so that the
source prior's own uncertainty reaches theta_E's posterior.
"""

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["OrderPrior", "OrderHyperprior", "HYPER_E_FOLDS", "DECAY_RANGE"]

HYPER_E_FOLDS = 3.0  # ln amplitude's hyperprior: the evidence's value +- 3 (a factor 20 either way)
DECAY_RANGE = (0.0, 3.0)  # the evidence search's decay bounds (nsmass.inference.source.DECAY_BOUNDS)


@dataclass(frozen=True)
class OrderPrior:
    """``sigma_n = amplitude (1 + n)^-decay`` for a coefficient of order ``n = n1 + n2``."""

    amplitude: float
    decay: float

    def __post_init__(self):
        if not (np.isfinite(self.amplitude) and self.amplitude > 0):
            raise InputError(f"the prior amplitude must be finite and > 0 (count arcsec), got {self.amplitude!r}")
        if not np.isfinite(self.decay):
            raise InputError(f"the prior decay must be finite, got {self.decay!r}")

    def sigma(self, basis):
        """Prior standard deviation of every coefficient of ``basis``, in its order (K,)."""
        n1, n2 = basis.indices
        return float(self.amplitude) * (1.0 + n1 + n2) ** (-float(self.decay))

    def to_dict(self):
        return {"amplitude": float(self.amplitude), "decay": float(self.decay),
                "law": "sigma_n = amplitude * (1 + n1 + n2)^-decay"}


@dataclass(frozen=True)
class OrderHyperprior:
    """The order law with random hyperparameters: ``ln amplitude ~ Uniform(ln lo, ln hi)``
    [count arcsec] and ``decay ~ Uniform(lo, hi)``; ``start`` an :class:`OrderPrior` inside
    the bounds (the evidence's choice: where NUTS starts, and what the collapsed model, which
    profiles the hyperparameters, uses)."""

    start: OrderPrior
    amplitude_bounds: tuple
    decay_bounds: tuple = DECAY_RANGE

    def __post_init__(self):
        if not isinstance(self.start, OrderPrior):
            raise InputError("the hyperprior's start must be an OrderPrior")
        alo, ahi = (float(v) for v in self.amplitude_bounds)
        dlo, dhi = (float(v) for v in self.decay_bounds)
        if not (np.isfinite(alo) and np.isfinite(ahi) and 0 < alo < ahi):
            raise InputError(f"the amplitude hyperprior needs 0 < lo < hi (count arcsec), got [{alo:g}, {ahi:g}]")
        if not (np.isfinite(dlo) and np.isfinite(dhi) and dlo < dhi):
            raise InputError(f"the decay hyperprior needs lo < hi, got [{dlo:g}, {dhi:g}]")
        if not (alo <= self.start.amplitude <= ahi and dlo <= self.start.decay <= dhi):
            raise InputError(f"the start (amplitude {self.start.amplitude:g}, decay {self.start.decay:g}) lies outside "
                             f"the hyperprior [{alo:g}, {ahi:g}] x [{dlo:g}, {dhi:g}]")

    @classmethod
    def around(cls, prior, e_folds=HYPER_E_FOLDS, decay_bounds=DECAY_RANGE):
        """``ln amplitude`` within ``e_folds`` of ``prior``'s, ``decay`` over ``decay_bounds``."""
        a = float(prior.amplitude)
        return cls(prior, (a * math.exp(-e_folds), a * math.exp(e_folds)), tuple(float(v) for v in decay_bounds))

    @staticmethod
    def log1n(basis):
        """``ln(1 + n1 + n2)`` of every coefficient of ``basis`` (K,): ``ln sigma_k = ln amplitude - decay * this``."""
        n1, n2 = basis.indices
        return np.log1p(np.asarray(n1 + n2, float))

    def interior_start(self, margin=1e-3):
        """``(ln amplitude, decay)`` of ``start``, moved ``margin`` of the range inside a bound it sits on
        (a chain cannot start on the edge of a uniform prior)."""
        u0, u1 = (math.log(float(v)) for v in self.amplitude_bounds)
        d0, d1 = (float(v) for v in self.decay_bounds)
        u = min(max(math.log(self.start.amplitude), u0 + margin * (u1 - u0)), u1 - margin * (u1 - u0))
        d = min(max(float(self.start.decay), d0 + margin * (d1 - d0)), d1 - margin * (d1 - d0))
        return u, d

    def to_dict(self):
        return {"law": "sigma_n = amplitude * (1 + n1 + n2)^-decay", "sampled": ["source_log_amplitude", "source_decay"],
                "log_amplitude": ["uniform", *(math.log(float(v)) for v in self.amplitude_bounds)],
                "decay": ["uniform", *(float(v) for v in self.decay_bounds)], "start": self.start.to_dict()}
