r"""The source model's systematic error on theta_E, calibrated on real galaxies.

A shapelet source with the evidence's prior (``--source auto``) does not hold a real
galaxy exactly: the prior, fitted to the galaxy as a whole, pulls on the structure near the
lens, and that moves theta_E by more than the statistical error says (on lenstronomy-rendered
HST galaxies, ``nsmass reproduce realgal``, noise-free images refit sigma's away from the
truth; ``benchmarks/studies/source_prior_bias.py``).  A globally wider prior removes that pull
without noise but leaves theta_E unconstrained with it (``benchmarks/studies/wide_prior.py``),
so the error is calibrated: its centre, ``theta_E + b sigma_stat`` (:func:`calibrated_centre`;
the study's fits lie low by about half a sigma_stat at every S/N, the prior's pull, and ``b`` is
the calibration images' median of ``(true - theta_E) / sigma_stat``, :func:`calibrate_shift`),
and about it, per side::

    sigma_total = hypot(s sigma_stat, f theta_E)

a scale ``s`` on the statistical error and a floor ``f`` in proportion to theta_E, with
``(s95, f95)`` for the 95 % interval (``1.96 hypot(s95 sigma_stat, f95 theta_E)``): the
real-galaxy pulls have heavier tails than a Gaussian.  The 95 % factors are held to
``1.96 s95 >= s`` and ``1.96 f95 >= f``, so that the 95 % interval holds the 68 % one at every
``sigma_stat / theta_E`` (calibrated apart, it was the narrower one below ~0.5 %).

Why both.  Where the noise decides what the evidence lets the source hold (the study's fainter
images), the pull the prior leaves on theta_E is measured in sigma_stat: the pulls' spread is
about the same at every theta_E and for smooth and clumpy galaxies alike, and a floor calibrated
there did not transfer to GalSim's clumpy galaxies nor to fainter images.  At the highest S/N
the source needs more structure than the evidence's largest basis holds, and what is left is an
error in proportion to theta_E that does not average down, a floor.  A scale calibrated at one
S/N alone under-covered one held-out run at 4x the photons (though not two others); the floor
lets the rule follow the S/N where a scale alone cannot, and on held-out runs the two perform
alike (docs/reproduction/source_systematic.md, with its tables by S/N).

Calibration (:func:`calibrate_hybrid`): the calibration images come in strata of S/N (study
runs at several photon counts).  For each floor ``f`` the scale ``s(f)`` is the smallest that
makes the pooled images cover their share exactly (an order statistic); ``f`` runs from 0 (a
scale alone) to the floor that covers with ``s = 1``, and the one chosen makes the coverage
the same in every stratum (the least n-weighted squared departure from the share; the middle of
the best set where several tie).  The factors and the images they came from are shipped in
``source_systematic.json`` (written by ``benchmarks/calibrate_source_systematic.py`` from study
runs; never by hand) and checked on images they were not calibrated on.  They hold for what the
study draws (41x41 pixels of 4 mas, 30-m J/H/K AO PSFs, theta_E 4-12 mas) over the S/N range
they were calibrated at (:func:`image_snr`, ``snr_range``); a fit whose image is brighter than
``SNR_MARGIN`` times its top, or fainter than its bottom over ``SNR_MARGIN``, is warned
(:meth:`SourceSystematic.snr_problem`).

The lens's own light (``--lens-light point``) is fitted beside the source, and the structure the
source does not hold near the lens moves its flux too: on the study's images its statistical
error covered about half of the truths at 68 % and four in five at 95 %, the fluxes lying low by
about a third of an error (docs/reproduction/source_systematic.md).  Its factors (:class:`FluxSystematic`, :func:`calibrate_flux`) are a centre shift and a
scale alone, ``flux + b_L err`` and ``s_L err`` (``s95_L`` for the 95 % interval, held to
``1.96 s95_L >= s_L``), calibrated on every study run's images that hold a lens light (the
calibration runs alone, 84 such images, left its 68th percentile too uncertain) and checked
run by run against the factors of all the other runs.
"""

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

__all__ = ["SourceSystematic", "FluxSystematic", "calibrate_flux", "load_systematic", "calibrate_scale", "calibrate_floor", "calibrate_hybrid", "calibrate_shift",
           "calibrated_centre", "total_errors", "coverage",
           "image_snr", "frames_snr", "from_dict",
           "SYSTEMATIC_FILE", "LEVELS", "RULE", "SNR_MARGIN"]

SYSTEMATIC_FILE = Path(__file__).with_name("source_systematic.json")
LEVELS = ((0.68, 1.0), (0.95, 1.96))  # (coverage, interval half-width in sigma_total)
SNR_MARGIN = 1.25  # an image outside the calibration's S/N range by more than this factor is warned
RULE = ("the intervals about theta_E + shift sigma_stat (sigma_stat the mean of err_minus and err_plus); "
        "sigma_total = hypot(scale sigma_stat, floor theta_E) per side (the 68 % interval); the 95 % interval is "
        "1.96 hypot(scale95 sigma_stat, floor95 theta_E)")


@dataclass(frozen=True)
class FluxSystematic:
    """Calibrated factors on the lens flux's statistical error (the interval about
    ``flux + shift err``, half-widths ``scale err`` and ``1.96 scale95 err``)."""

    shift: float
    scale: float
    scale95: float
    n_images: int
    coverage68: float  # on the calibration images, with the factors
    coverage95: float
    coverage68_stat: float  # ... and with the statistical error alone
    coverage95_stat: float
    seeds: tuple = ()  # the study runs calibrated on

    def intervals(self, flux, err):
        """``{lens_flux_calibrated, lens_flux_err_total, lens_flux_interval68,
        lens_flux_interval95}`` of one fit's ``flux +- err`` [photons]."""
        c = float(flux) + self.shift * float(err)
        e, e95 = self.scale * float(err), 1.96 * self.scale95 * float(err)
        return {"lens_flux_calibrated": c, "lens_flux_err_total": e, "lens_flux_interval68": [max(0.0, c - e), c + e],
                "lens_flux_interval95": [max(0.0, c - e95), c + e95]}  # (light is never negative)


def calibrate_flux(flux_true, flux_fit, err, seeds=()):
    """A :class:`FluxSystematic` from fits of known lens fluxes: the shift the median of
    ``(true - fit) / err`` (:func:`calibrate_shift`), then about the shifted centre the
    smallest scales that cover 68 % at 1 and 95 % at 1.96 ``scale err`` (order statistics), the
    95 % one held to ``1.96 scale95 >= scale``; ``seeds``: the study runs they came from."""
    t, f, e = (np.asarray(v, float) for v in (flux_true, flux_fit, err))
    if not (t.size and np.all(np.isfinite(f)) and np.all(np.isfinite(e)) and np.all(e > 0)):
        raise ValueError("every lens flux fit needs a finite flux and a finite error > 0 to calibrate on")
    b = calibrate_shift(t, f, e, e)
    c = f + b * e
    need = np.abs(c - t) / e  # (each fit's scale at k = 1)
    s68 = _order_statistic(need, 0.68)
    s95 = max(_order_statistic(need / 1.96, 0.95), s68 / 1.96)
    return FluxSystematic(b, s68, s95, int(t.size), float(np.mean(need <= s68)), float(np.mean(need <= 1.96 * s95)),
                          float(np.mean(np.abs(f - t) <= e)), float(np.mean(np.abs(f - t) <= 1.96 * e)), tuple(seeds))


def _order_statistic(need, share):
    """The ``ceil(share n)``-th smallest of ``need`` (a hair above: it is covered itself)."""
    return float(np.sort(need)[math.ceil(share * need.size - 1e-9) - 1]) * (1 + 1e-12)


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
    floor: float = 0.0  # f: in proportion to theta_E, added to s sigma_stat in quadrature (0 in older files)
    floor95: float = 0.0
    shift: float = 0.0  # b: the intervals' centre theta_E + b sigma_stat (calibrated_centre; 0 in older files)
    lens_flux: FluxSystematic = None  # the lens light's factors (None in older files)

    def to_dict(self):
        d = asdict(self)
        d["seeds"] = list(self.seeds)
        d["snr_range"] = None if self.snr_range is None else list(self.snr_range)
        d["rule"] = RULE
        return d

    def snr_problem(self, snr):
        """A warning (str) when an image of S/N ``snr`` (:func:`image_snr`) is brighter than
        ``SNR_MARGIN`` times the calibration's largest or fainter than its smallest over
        ``SNR_MARGIN``, else None."""
        if self.snr_range is None or not np.isfinite(snr):
            return None
        lo, hi = self.snr_range
        if snr > SNR_MARGIN * hi:
            side, risk = "above", "may be too small"
        elif snr < lo / SNR_MARGIN:
            side, risk = "below", "may be too small or too large"
        else:
            return None
        return (f"this image's S/N ({snr:.0f}: its total flux over its noise) is {side} the {lo:.0f}-{hi:.0f} the "
                f"source systematic was calibrated at: its total errors are untested there and {risk} "
                "(docs/reproduction/source_systematic.md)")

    def for_frames(self, frames):
        """What a fit stores of the factors: :meth:`to_dict` plus the frames' S/N
        (:func:`frames_snr`, ``snr``) and its warning or None (``snr_problem``)."""
        snr = frames_snr(frames)
        return self.to_dict() | {"snr": snr, "snr_problem": self.snr_problem(snr)}

    def describe(self):
        """The rule with its factors, in words (what ``scan`` and ``summarize`` print)."""
        if not (self.floor or self.floor95):
            rule = f"errors x {self.scale:.3g}; x {self.scale95:.3g} for the 95 % interval"
        else:
            rule = (f"hypot({self.scale:.3g} sigma, {100 * self.floor:.3g} % of theta_E); hypot({self.scale95:.3g} "
                    f"sigma, {100 * self.floor95:.3g} % of theta_E) for the 95 % interval")
        return rule if not self.shift else f"centred on theta_E {self.shift:+.3g} sigma; " + rule

    def intervals(self, theta, err_minus, err_plus):
        """``{theta_e_calibrated, err_minus_total, err_plus_total, interval68, interval95}`` of
        one fit: the intervals about the calibrated centre (:func:`calibrated_centre`), their
        lower ends held at 0."""
        c = float(calibrated_centre(theta, err_minus, err_plus, self.shift))
        em, ep = (float(v) for v in total_errors(err_minus, err_plus, self.scale, self.floor, c))
        em95, ep95 = (float(v) for v in total_errors(err_minus, err_plus, self.scale95, self.floor95, c))
        return {"theta_e_calibrated": c, "err_minus_total": em, "err_plus_total": ep,
                "interval68": [max(0.0, c - em), c + ep],  # (an Einstein radius is never below 0)
                "interval95": [max(0.0, c - 1.96 * em95), c + 1.96 * ep95]}


def load_systematic(model="auto", path=SYSTEMATIC_FILE):
    """The shipped :class:`SourceSystematic` of ``model``, or None where none is calibrated."""
    path = Path(path)
    if not path.exists():
        return None
    return from_dict(model, json.loads(path.read_text()).get(model))


def from_dict(model, d):
    """A :class:`SourceSystematic` from its :meth:`~SourceSystematic.to_dict` (or a file's
    entry; older ones without ``snr_range`` or the floors), None for None."""
    if d is None:
        return None
    snr = d.get("snr_range")
    fl = d.get("lens_flux")
    return SourceSystematic(model, float(d["scale"]), float(d["scale95"]), int(d["n_images"]), tuple(d["seeds"]),
                            float(d["coverage68"]), float(d["coverage95"]), str(d["written_by"]),
                            None if snr is None else (float(snr[0]), float(snr[1])), float(d.get("floor", 0.0)),
                            float(d.get("floor95", 0.0)), float(d.get("shift", 0.0)),
                            None if fl is None else FluxSystematic(**{k: tuple(fl[k]) if k == "seeds" else fl[k]
                                                                       for k in FluxSystematic.__dataclass_fields__
                                                                       if k in fl}))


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


def _sigma_stat(err_minus, err_plus):
    """The mean of the finite ones of ``err_minus``, ``err_plus`` (0 where neither is)."""
    em, ep = np.asarray(err_minus, float), np.asarray(err_plus, float)
    return np.where(np.isfinite(em) & np.isfinite(ep), 0.5 * (em + ep),
                    np.where(np.isfinite(em), em, np.where(np.isfinite(ep), ep, 0.0)))


def calibrated_centre(theta, err_minus, err_plus, shift):
    """``theta + shift sigma_stat``, ``sigma_stat`` the mean of the finite ones of ``err_minus``,
    ``err_plus`` (``theta`` where neither is: no shift without an error to scale it)."""
    return np.asarray(theta, float) + float(shift) * _sigma_stat(err_minus, err_plus)


def calibrate_shift(theta_true, theta_fit, err_minus, err_plus):
    """The median of ``(theta_true - theta_fit) / sigma_stat`` (``sigma_stat`` as in
    :func:`calibrated_centre`; the median, as the pulls' tails are heavy): the centre shift that
    leaves the calibration images' pulls without a median offset."""
    t, th = np.asarray(theta_true, float), np.asarray(theta_fit, float)
    sig = _sigma_stat(err_minus, err_plus)
    z = (t - th) / np.where(sig > 0, sig, np.nan)
    z = z[np.isfinite(z)]
    if not z.size:
        raise ValueError("no fit with a finite error to calibrate the shift on")
    return float(np.median(z))


def total_errors(err_minus, err_plus, scale, floor=0.0, theta=0.0):
    """``(err_minus, err_plus)`` scaled by ``scale``, with ``floor * theta`` added in quadrature."""
    fl = floor * np.asarray(theta, float)
    return (np.hypot(scale * np.asarray(err_minus, float), fl), np.hypot(scale * np.asarray(err_plus, float), fl))


def coverage(theta_true, theta_fit, err_minus, err_plus, k=1.0):
    """Share of fits whose ``k``-sigma interval (the side towards the truth) holds the truth."""
    t, th = np.asarray(theta_true, float), np.asarray(theta_fit, float)
    side = np.where(th > t, np.asarray(err_minus, float), np.asarray(err_plus, float))
    return float(np.mean(np.abs(th - t) <= k * side))


def calibrate_scale(theta_true, theta_fit, err_minus, err_plus, levels=LEVELS):
    """The smallest ``s`` for which every ``(share, k)`` of ``levels`` covers at least
    ``share`` of the fits with the errors scaled by ``s``: the ``ceil(share n)``-th smallest
    ``|offset| / (k sigma)`` (sigma the side towards the truth), the largest over ``levels``.
    Below 1 where the statistical errors over-cover.  (A scale alone: :func:`calibrate_hybrid`
    with its floor at 0.)"""
    t, th, side = _side(theta_true, theta_fit, err_minus, err_plus)
    # (1 + 1e-12): the order statistic itself is covered, not lost to the rounding of k * s * sigma
    return max(_needed_scale(t, th, side, 0.0, share, k) for share, k in levels)


def _side(theta_true, theta_fit, err_minus, err_plus):
    t, th = np.asarray(theta_true, float), np.asarray(theta_fit, float)
    side = np.where(th > t, np.asarray(err_minus, float), np.asarray(err_plus, float))
    if not (t.size and np.all(np.isfinite(side)) and np.all(side > 0) and np.all(np.isfinite(th)) and np.all(th > 0)):
        raise ValueError("every fit needs a finite theta_E > 0 and finite errors > 0 to calibrate on")
    return t, th, side


def _needed_scale(t, th, side, floor, share, k):
    """The smallest ``s`` for which ``k hypot(s side, floor th)`` covers ``share`` of the fits:
    each fit needs ``sqrt((|offset| / k)^2 - (floor th)^2) / side`` (0 where the floor covers it)."""
    return _order_statistic(np.sqrt(np.maximum(0.0, (np.abs(th - t) / k) ** 2 - (floor * th) ** 2)) / side, share)


def _needed_floor(t, th, side, share, k):
    """The smallest ``f`` for which ``k hypot(side, f th)`` covers ``share`` of the fits: each
    fit needs ``sqrt((|offset| / k)^2 - side^2) / th`` (0 where its statistical error covers it)."""
    return _order_statistic(np.sqrt(np.maximum(0.0, (np.abs(th - t) / k) ** 2 - side**2)) / th, share)


def calibrate_floor(theta_true, theta_fit, err_minus, err_plus, share, k):
    """A floor alone on the statistical errors: the smallest ``f`` for which
    ``hypot(sigma, f theta)`` covers ``share`` of the fits at ``k`` sigma (an order statistic;
    :func:`calibrate_hybrid`'s largest trial floor)."""
    return _needed_floor(*_side(theta_true, theta_fit, err_minus, err_plus), share, k)


def calibrate_hybrid(strata, share, k, n_floors=2001, holds=None):
    """``(s, f, coverages)``: the scale and floor of ``sigma_total = hypot(s sigma, f theta)``
    whose ``k``-sigma_total interval covers ``share`` of the pooled fits, with ``f`` the one
    that makes the coverage of each stratum closest to ``share`` (the least sum of
    ``n (coverage - share)^2``; the middle of the best set where several tie).  The trial
    floors, ``n_floors`` of them, run from 0 (a scale alone, :func:`calibrate_scale`) to the floor
    that covers with ``s = 1`` (a floor alone on the statistical errors in quadrature): the
    systematic never shrinks the statistical error.  ``strata``: ``(theta_true, theta_fit,
    err_minus, err_plus)`` per stratum (the study's runs at one S/N); ``coverages``: each
    stratum's with ``(s, f)``.  One stratum cannot tell a scale from a floor: it gets the scale
    alone (``f = 0``).

    ``holds``: ``(s0, f0, k0)`` of an interval ``k0 hypot(s0 sigma, f0 theta)`` that this one
    must hold at every ``sigma / theta`` (the 95 % interval the 68 %): ``k s >= k0 s0`` and
    ``k f >= k0 f0``.  Calibrated apart, the 95 % floor came out below the 68 %'s / 1.96, and
    the 95 % interval was the narrower one wherever ``sigma_stat / theta_E`` fell below ~0.5 %
    (a 71 x 71 image at 6e6 photons: 0.4 %)."""
    parts = [_side(*g) for g in strata]
    t, th, side = (np.concatenate(v) for v in zip(*parts))
    s_min, f_min = (0.0, 0.0) if holds is None else (holds[2] * holds[0] / k, holds[2] * holds[1] / k)
    f_one = max(_needed_floor(t, th, side, share, k), f_min)
    floors = np.linspace(f_min, f_one, n_floors) if len(parts) > 1 else np.full(1, f_min)
    rows = []
    for f in floors:
        s = max(_needed_scale(t, th, side, f, share, k), 1.0 if f > 0 else 0.0, s_min)
        cov = [float(np.mean(np.abs(b - a) <= k * np.hypot(s * c, f * b))) for a, b, c in parts]
        rows.append((sum(p[0].size * (c - share) ** 2 for p, c in zip(parts, cov)), s, float(f), cov))
    cost = np.array([r[0] for r in rows])
    best = np.flatnonzero(cost <= cost.min() + 1e-12)
    _, s, f, cov = rows[int(best[best.size // 2])]
    return s, f, cov
