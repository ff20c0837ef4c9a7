"""The rules every command applies to a set of theta_E fits, written once.

* **bracket edge**: a fit within :data:`EDGE_FRACTION` of the searched range's width of
  either end sits on the edge -- its minimum may lie outside, its error is truncated
  (``scan``'s grid, ``mc``'s and ``grid``'s brackets);
* **sigma / theta**: the scatter of repeated fits is half their 16-84 percentile range
  (robust to a few edge fits; equal to the standard deviation for a Gaussian), divided by
  the true theta_E (``mc``, ``forecast``, ``grid``);
* **bias**: mean fit - truth, in standard errors of the mean; warned above
  :data:`BIAS_SE_WARN` (``mc``, ``grid``).

Each JSON that reports one of these names the rule (``RULES``).
"""

import math

import numpy as np

__all__ = ["EDGE_FRACTION", "BIAS_SE_WARN", "RULES", "at_bracket_edge", "scatter", "bias_check"]

EDGE_FRACTION = 1e-3
BIAS_SE_WARN = 3.0
RULES = {"bracket_edge": f"within {EDGE_FRACTION:g} x (hi - lo) of an end of the searched range",
         "sigma_rel": "half the 16-84 percentile range of the fits / true theta_E",
         "bias_warning": f"|mean - true| > {BIAS_SE_WARN:g} standard errors of the mean"}


def at_bracket_edge(theta, lo, hi):
    """True where ``theta`` sits within ``EDGE_FRACTION (hi - lo)`` of ``lo`` or ``hi``
    (an array for an array)."""
    t = np.asarray(theta, float)
    tol = EDGE_FRACTION * (hi - lo)
    out = (t <= lo + tol) | (t >= hi - tol)
    return bool(out) if out.ndim == 0 else out


def scatter(best):
    """Half the 16-84 percentile range of ``best`` (the sigma of repeated fits)."""
    b = np.asarray(best, float)
    p16, p84 = np.percentile(b, [16, 84])
    return 0.5 * float(p84 - p16)


def bias_check(best, truth):
    """``{bias, se, bias_se, biased}``: mean - truth, its standard error, their ratio and
    whether it passes :data:`BIAS_SE_WARN` (needs >= 2 fits; else se and the ratio are nan)."""
    b = np.asarray(best, float)
    bias = float(b.mean() - truth)
    se = float(np.std(b, ddof=1) / math.sqrt(b.size)) if b.size > 1 else float("nan")
    ratio = bias / se if se > 0 else float("nan")
    return {"bias": bias, "se": se, "bias_se": ratio, "biased": bool(np.isfinite(ratio) and abs(ratio) > BIAS_SE_WARN)}
