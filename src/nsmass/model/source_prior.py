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
"""

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

__all__ = ["OrderPrior"]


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
