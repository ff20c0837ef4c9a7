r"""The source model's systematic error on theta_E, calibrated on real galaxies.

A shapelet source with the evidence's prior (``--source auto``) does not hold a real
galaxy exactly: the prior, fitted to the galaxy as a whole, is too tight for the structure
near the lens, and its pull moves theta_E by more than the statistical error says (on
lenstronomy-rendered HST galaxies, ``nsmass reproduce realgal``, noise-free images refit
sigma's away from the truth; ``benchmarks/studies/source_prior_bias.py``).  A globally wider
prior removes that pull without noise but leaves theta_E unconstrained with it
(``benchmarks/studies/wide_prior.py``), so until a source model with local freedom is built,
the error is calibrated: a floor proportional to theta_E is added in quadrature::

    sigma_total^2 = sigma_stat^2 + (f theta_E)^2

with ``f`` the smallest fraction for which the 68 % interval (1 sigma_total) covers 68 % of a
calibration set of study images (:func:`calibrate_fraction`).  The real-galaxy pulls have
heavier tails than a Gaussian (a few galaxies are fitted far off), so the 95 % interval gets
its own fraction ``f95``, the smallest for which 1.96 sigma_total covers 95 %: one Gaussian
floor cannot do both without over-covering at 68 %.  The fractions and the images they came
from are shipped in
``source_systematic.json`` (written by ``benchmarks/calibrate_source_systematic.py``
from study runs; never by hand) and checked on images it was not calibrated on.

It holds for what the study draws (41x41 pixels of 4 mas, 2e6 galaxy photons, 30-m
J/H/K AO PSFs, theta_E 4-12 mas): the floor does not shrink with more photons, so at a
higher signal-to-noise it dominates; at a much lower one it is conservative.
"""

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

__all__ = ["SourceSystematic", "load_systematic", "calibrate_fraction", "total_errors", "coverage",
           "SYSTEMATIC_FILE", "LEVELS"]

SYSTEMATIC_FILE = Path(__file__).with_name("source_systematic.json")
LEVELS = ((0.68, 1.0), (0.95, 1.96))  # (coverage, interval half-width in sigma_total)


@dataclass(frozen=True)
class SourceSystematic:
    """A calibrated fractional floor on theta_E's error for one source model."""

    model: str
    fraction: float  # f: the 68 % interval's, and sigma_total's
    fraction95: float  # the 95 % interval's
    n_images: int
    seeds: tuple
    coverage68: float  # on the calibration images, with the floor
    coverage95: float
    written_by: str

    def to_dict(self):
        d = asdict(self)
        d["seeds"] = list(self.seeds)
        d["rule"] = ("sigma_total^2 = sigma_stat^2 + (fraction * theta_E)^2 per side (the 68 % interval); the 95 % "
                     "interval is 1.96 x the same with fraction95")
        return d

    def intervals(self, theta, err_minus, err_plus):
        """``{err_minus_total, err_plus_total, interval68, interval95}`` of one fit."""
        em, ep = (float(v) for v in total_errors(theta, err_minus, err_plus, self.fraction))
        em95, ep95 = (float(v) for v in total_errors(theta, err_minus, err_plus, self.fraction95))
        return {"err_minus_total": em, "err_plus_total": ep, "interval68": [theta - em, theta + ep],
                "interval95": [theta - 1.96 * em95, theta + 1.96 * ep95]}


def load_systematic(model="auto", path=SYSTEMATIC_FILE):
    """The shipped :class:`SourceSystematic` of ``model``, or None where none is calibrated."""
    path = Path(path)
    if not path.exists():
        return None
    d = json.loads(path.read_text()).get(model)
    if d is None:
        return None
    return SourceSystematic(model, float(d["fraction"]), float(d["fraction95"]), int(d["n_images"]), tuple(d["seeds"]),
                            float(d["coverage68"]), float(d["coverage95"]), str(d["written_by"]))


def total_errors(theta, err_minus, err_plus, fraction):
    """``(err_minus, err_plus)`` with the floor ``fraction * theta`` added in quadrature."""
    floor = fraction * np.asarray(theta, float)
    return np.hypot(err_minus, floor), np.hypot(err_plus, floor)


def coverage(theta_true, theta_fit, err_minus, err_plus, k=1.0):
    """Share of fits whose ``k``-sigma interval (the side towards the truth) holds the truth."""
    t, th = np.asarray(theta_true, float), np.asarray(theta_fit, float)
    side = np.where(th > t, np.asarray(err_minus, float), np.asarray(err_plus, float))
    return float(np.mean(np.abs(th - t) <= k * side))


def calibrate_fraction(theta_true, theta_fit, err_minus, err_plus, levels=LEVELS, tol=1e-5):
    """The smallest ``f`` for which every ``(share, k)`` of ``levels`` covers at least
    ``share`` of the fits with the floor ``f theta_fit`` (bisection: coverage grows with
    ``f``).  0 where the statistical errors already cover."""
    def ok(f):
        em, ep = total_errors(theta_fit, err_minus, err_plus, f)
        return all(coverage(theta_true, theta_fit, em, ep, k) >= share for share, k in levels)

    if ok(0.0):
        return 0.0
    lo, hi = 0.0, 1.0
    while not ok(hi):
        hi *= 2.0
        if hi > 1e3:
            raise ValueError("no floor makes these fits cover (a fit with a zero or non-finite theta?)")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi
