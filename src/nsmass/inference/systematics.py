r"""The source model's systematic error on theta_E, calibrated on real galaxies.

A shapelet source with the evidence's prior (``--source auto``) does not hold a real
galaxy exactly: the prior, fitted to the galaxy as a whole, pulls on the structure near the
lens, and that moves theta_E by more than the statistical error says (on lenstronomy-rendered
HST galaxies, ``nsmass reproduce realgal``, noise-free images refit sigma's away from the
truth; ``benchmarks/studies/source_prior_bias.py``).  A globally wider prior removes that pull
without noise but leaves theta_E unconstrained with it (``benchmarks/studies/wide_prior.py``),
so the error is calibrated: the statistical errors are scaled by a factor ``s``::

    sigma_total = s sigma_stat   (per side)

with ``s`` the smallest factor for which the 68 % interval (1 sigma_total) covers 68 % of a
calibration set of study images (:func:`calibrate_scale`).  The real-galaxy pulls have heavier
tails than a Gaussian (a few galaxies are fitted far off), so the 95 % interval gets its own
factor ``s95``, the smallest for which 1.96 s95 sigma_stat covers 95 %.

Why a scale and not a floor proportional to theta_E (what was shipped before): the evidence
sets the prior where the data stop determining the source, at the noise, so the pull it leaves
on theta_E is measured in sigma_stat -- the pulls' spread is about the same at every theta_E and
for smooth and clumpy galaxies alike, while the relative error varies tenfold over the study's
theta_E range (the tables of docs/reproduction/source_systematic.md, written by
``benchmarks/calibrate_source_systematic.py``).  A floor calibrated on the AEGIS galaxies did not
transfer to GalSim's clumpy RandomKnots galaxies; the scale does (the same page).

The factors and the images they came from are shipped in ``source_systematic.json`` (written by
the script from study runs; never by hand) and checked on images they were not calibrated on.
They hold for what the study draws (41x41 pixels of 4 mas, 2e6 galaxy photons, 30-m J/H/K AO
PSFs, theta_E 4-12 mas).  Away from that S/N they were checked on held-out runs (``reproduce
realgal --photons``): at 4x fewer photons they still cover; at 4x more they do not (the source
needs more structure than the largest basis of the evidence's ladder holds, and its pull grows
faster than sigma_stat).  So the calibration records the S/N it was made at (:func:`image_snr`,
``snr_range``), and a fit whose image is brighter than ``SNR_MARGIN`` times that is warned
(:meth:`SourceSystematic.snr_problem`).
"""

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

__all__ = ["SourceSystematic", "load_systematic", "calibrate_scale", "total_errors", "coverage", "image_snr",
           "frames_snr",
           "SYSTEMATIC_FILE", "LEVELS", "RULE", "SNR_MARGIN"]

SYSTEMATIC_FILE = Path(__file__).with_name("source_systematic.json")
LEVELS = ((0.68, 1.0), (0.95, 1.96))  # (coverage, interval half-width in sigma_total)
SNR_MARGIN = 1.25  # an image brighter than this times the calibration's largest S/N is warned
RULE = ("sigma_total = scale * sigma_stat per side (the 68 % interval); the 95 % interval is 1.96 x scale95 x "
        "sigma_stat")


@dataclass(frozen=True)
class SourceSystematic:
    """Calibrated factors on theta_E's statistical errors for one source model."""

    model: str
    scale: float  # s: the 68 % interval's, and sigma_total's
    scale95: float  # the 95 % interval's
    n_images: int
    seeds: tuple
    coverage68: float  # on the calibration images, with the factors
    coverage95: float
    written_by: str
    snr_range: tuple = None  # (lo, hi): the calibration images' S/N (image_snr); None in older files

    def to_dict(self):
        d = asdict(self)
        d["seeds"] = list(self.seeds)
        d["snr_range"] = None if self.snr_range is None else list(self.snr_range)
        d["rule"] = RULE
        return d

    def snr_problem(self, snr):
        """A warning (str) when an image of S/N ``snr`` (:func:`image_snr`) is brighter than
        ``SNR_MARGIN`` times the calibration's largest, else None."""
        if self.snr_range is None or not np.isfinite(snr) or snr <= SNR_MARGIN * self.snr_range[1]:
            return None
        lo, hi = self.snr_range
        return (f"this image's S/N ({snr:.0f}: its total flux over its noise) is above the {lo:.0f}-{hi:.0f} the "
                "source systematic was calibrated at: on brighter held-out images the scaled errors under-covered "
                "(docs/reproduction/source_systematic.md), so the total errors may be too small")

    def for_frames(self, frames):
        """What a fit stores of the factors: :meth:`to_dict` plus the frames' S/N
        (:func:`frames_snr`, ``snr``) and its warning or None (``snr_problem``)."""
        snr = frames_snr(frames)
        return self.to_dict() | {"snr": snr, "snr_problem": self.snr_problem(snr)}

    def intervals(self, theta, err_minus, err_plus):
        """``{err_minus_total, err_plus_total, interval68, interval95}`` of one fit."""
        em, ep = (float(v) for v in total_errors(err_minus, err_plus, self.scale))
        em95, ep95 = (float(v) for v in total_errors(err_minus, err_plus, self.scale95))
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
    snr = d.get("snr_range")
    return SourceSystematic(model, float(d["scale"]), float(d["scale95"]), int(d["n_images"]), tuple(d["seeds"]),
                            float(d["coverage68"]), float(d["coverage95"]), str(d["written_by"]),
                            None if snr is None else (float(snr[0]), float(snr[1])))


def image_snr(image, variance):
    """The S/N of an image's total flux: ``sum(image) / sqrt(sum(variance))`` over the pixels
    with a finite, positive variance (sky-subtracted counts; the variance holds the sky)."""
    d, v = np.asarray(image, float), np.asarray(variance, float)
    good = np.isfinite(d) & np.isfinite(v) & (v > 0)
    return float(np.sum(d[good]) / math.sqrt(np.sum(v[good]))) if good.any() else float("nan")


def frames_snr(frames):
    """The total-flux S/N of one or several exposures (each :func:`image_snr` over its
    unmasked pixels, added in quadrature): what :meth:`SourceSystematic.snr_problem` judges."""
    parts = []
    for f in frames:
        w = np.asarray(f.weights, float)
        good = w > 0
        parts.append(image_snr(np.asarray(f.clean_image, float)[good], 1.0 / w[good]))
    return float(np.sqrt(np.sum(np.square(parts))))


def total_errors(err_minus, err_plus, scale):
    """``(err_minus, err_plus)`` scaled by ``scale``."""
    return scale * np.asarray(err_minus, float), scale * np.asarray(err_plus, float)


def coverage(theta_true, theta_fit, err_minus, err_plus, k=1.0):
    """Share of fits whose ``k``-sigma interval (the side towards the truth) holds the truth."""
    t, th = np.asarray(theta_true, float), np.asarray(theta_fit, float)
    side = np.where(th > t, np.asarray(err_minus, float), np.asarray(err_plus, float))
    return float(np.mean(np.abs(th - t) <= k * side))


def calibrate_scale(theta_true, theta_fit, err_minus, err_plus, levels=LEVELS):
    """The smallest ``s`` for which every ``(share, k)`` of ``levels`` covers at least
    ``share`` of the fits with the errors scaled by ``s``: the ``ceil(share n)``-th smallest
    ``|offset| / (k sigma)`` (sigma the side towards the truth), the largest over ``levels``.
    Below 1 where the statistical errors over-cover."""
    t, th = np.asarray(theta_true, float), np.asarray(theta_fit, float)
    side = np.where(th > t, np.asarray(err_minus, float), np.asarray(err_plus, float))
    if not (t.size and np.all(np.isfinite(side)) and np.all(side > 0) and np.all(np.isfinite(th))):
        raise ValueError("every fit needs a finite theta_E and finite errors > 0 to calibrate on")
    z = np.sort(np.abs(th - t) / side)
    # (1 + 1e-12): the order statistic itself is covered, not lost to the rounding of k * s * sigma
    return float(max(z[math.ceil(share * z.size - 1e-9) - 1] / k for share, k in levels)) * (1 + 1e-12)
