"""theta_E's posterior from an evidence curve: ``p(theta_E | d) ∝ Z(theta_E)`` on a grid.

For source models whose hyperparameters are profiled at every theta_E (the local patch,
:mod:`~nsmass.inference.local_source`; the pixelated source, :mod:`~nsmass.inference.pixel_source`)
the curve ``-2 ln Z(theta_E)`` is a function that costs a build per point.  With a flat prior
on theta_E its mode and quantiles are the estimate and intervals: :func:`evidence_posterior`
places the points (a coarse grid, Brent within the best bracket and the pilot's, the mode
the lowest point of all, a fine grid over +-5 widths about it) and integrates by the trapezium rule.
"""

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar

__all__ = ["EvidenceCurve", "evidence_posterior", "quantiles", "one_sided"]


def quantiles(t, v, qs):
    """Quantiles ``qs`` of the density ``exp(-v/2)`` on the sorted points ``t`` (trapezia)."""
    p = np.exp(-0.5 * (v - v.min()))
    c = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(t))])
    c /= c[-1]
    return [float(np.interp(q, c, t)) for q in qs]


@dataclass
class EvidenceCurve:
    """The posterior's mode, its 68 / 95 % intervals and the points evaluated."""

    theta_e: float
    interval68: tuple
    interval95: tuple
    grid: np.ndarray = field(repr=False)
    neg2lnz: np.ndarray = field(repr=False)
    at_end: bool = False
    width: float = float("nan")  # the curvature's sigma at the mode (a parabola through its five nearest points)

    @property
    def err_minus(self):
        return self.theta_e - self.interval68[0]

    @property
    def err_plus(self):
        return self.interval68[1] - self.theta_e

    @property
    def sigma(self):
        return 0.5 * (self.interval68[1] - self.interval68[0])


def evidence_posterior(value, lo, hi, pilot, *, n_grid=9, refine=15, coarse=None, xatol=1e-4):
    """theta_E's posterior of ``value(theta) -> -2 ln Z`` over ``[lo, hi]`` (flat prior):
    ``n_grid`` points, Brent for the mode within the lowest point's bracket and, when
    ``pilot`` (None: none) lies outside it, within the pilot's (a narrow peak can fall between
    coarse points), to ``xatol`` of the bracket's width, ``refine`` points over +-5 widths (a parabola's through the five nearest) about
    the mode; ``coarse``: the coarse points themselves (sorted, >= 3; a scan's grid) instead.
    ``value`` is called once per distinct theta.  Returns an :class:`EvidenceCurve`."""
    memo = {}

    def f(t):
        if t not in memo:
            memo[t] = float(value(t))
        return memo[t]

    coarse = np.linspace(lo, hi, n_grid) if coarse is None else np.asarray(coarse, float)
    n_grid = len(coarse)
    i = int(np.argmin([f(t) for t in coarse]))
    step = coarse[1] - coarse[0]
    brackets = [(coarse[max(i - 1, 0)], coarse[min(i + 1, n_grid - 1)])]
    if pilot is not None and not brackets[0][0] <= pilot <= brackets[0][1]:
        brackets.append((max(lo, pilot - step), min(hi, pilot + step)))
    for a, b in brackets:
        f(float(minimize_scalar(f, bounds=(a, b), method="bounded", options={"xatol": xatol * (b - a)}).x))
    # the mode: the lowest point evaluated (Brent's answer can lie above a coarse point of its
    # bracket where the well is narrower than the grid's step, e.g. at high S/N)
    t = min(memo, key=memo.get)
    j = int(np.searchsorted(coarse, t))
    a, b = coarse[max(j - 1, 0)], coarse[min(j, n_grid - 1)]
    if b <= a:
        a, b = coarse[max(j - 2, 0)], coarse[min(j + 1, n_grid - 1)]
    ts = np.array(sorted(memo))
    vs = np.array([memo[k] for k in ts])
    near = np.argsort(np.abs(ts - t))[:5]
    c2 = np.polyfit(ts[near] - t, vs[near], 2)[0]
    width = 1.0 / math.sqrt(c2) if c2 > 0 else (b - a)
    for tt in np.linspace(max(lo, t - 5 * width), min(hi, t + 5 * width), refine):
        f(float(tt))
    ts = np.array(sorted(memo))
    vs = np.array([memo[k] for k in ts])
    q16, q84, q025, q975 = quantiles(ts, vs, (0.16, 0.84, 0.025, 0.975))
    at_end = t - lo < 1e-3 * (hi - lo) or hi - t < 1e-3 * (hi - lo)
    return EvidenceCurve(t, (q16, q84), (q025, q975), ts, vs, at_end, 1.0 / math.sqrt(c2) if c2 > 0 else float("nan"))

def one_sided(curve, lo, hi):
    """The one-sided 95 % bound of a posterior at an end of ``[lo, hi]``: ``{"kind": "upper",
    "theta_e": the 95 % point}`` at the lower end, ``{"kind": "lower", ...: the 5 % point}`` at the
    upper end; None inside."""
    if not curve.at_end:
        return None
    low = curve.theta_e - lo < hi - curve.theta_e
    q = quantiles(curve.grid, curve.neg2lnz, (0.95 if low else 0.05,))[0]
    return {"kind": "upper" if low else "lower", "theta_e": q}
