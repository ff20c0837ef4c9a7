"""The real-galaxy study's summary of stored rows, by hand: a fit without a curvature sigma is
left out of the pulls' moments (and counted), and the fits at the range's end are scored by
their one-sided 95 % limits."""

import numpy as np
import pytest

from nsmass.studies.realgal import THETA_RANGE, _summary


def _row(i, true, fit, sigma, limit=None):
    return {"index": i, "truth": {"theta_e": true, "lens_flux": 0.0},
            "fits": {"auto": {"theta_e": fit, "err_minus": 1e-3, "err_plus": 1e-3, "sigma": sigma,
                              "reduced_chi2": 1.0, "chi2_sigma": 0.0, "near_sigma": 0.0, "warned": limit is not None,
                              "wall_s": 1.0, "limit95": limit}}}


def test_summary_leaves_out_fits_without_sigma_and_scores_the_limits():
    lo, hi = THETA_RANGE
    rows = [_row(0, 0.008, 0.0085, 5e-4),  # pull +1
            _row(1, 0.006, 0.0050, 5e-4),  # pull -2
            _row(2, 0.007, lo, None, {"kind": "upper", "theta_e": 0.0075}),  # the truth below: held
            _row(3, 0.009, lo, 1e-3, {"kind": "upper", "theta_e": 0.0040}),  # the truth above: missed
            _row(4, 0.010, hi, 2e-3, {"kind": "lower", "theta_e": 0.0090}),  # the truth above: held
            _row(5, 0.011, hi, 2e-3, {"kind": "lower", "theta_e": None})]  # no limit found: not scored
    s = _summary(rows, "auto")
    pulls = np.array([1.0, -2.0, (lo - 0.009) / 1e-3, (hi - 0.010) / 2e-3, (hi - 0.011) / 2e-3])
    assert s["n"] == 6 and s["n_no_sigma"] == 1
    assert s["mean_pull"] == pytest.approx(pulls.mean(), rel=1e-12)
    assert s["rms_pull"] == pytest.approx(np.sqrt(np.mean(pulls**2)), rel=1e-12)
    assert (s["n_at_edge"], s["n_limits"], s["n_limits_holding"]) == (4, 3, 2)  # (the shipped systematic's keys)
