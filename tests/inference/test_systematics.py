"""The calibrated systematic floor on theta_E (nsmass.inference.systematics) against the
order statistics it must reproduce, and the shipped calibration against its own record."""

import json

import numpy as np
import pytest

from nsmass.inference.systematics import (SYSTEMATIC_FILE, calibrate_fraction, coverage, load_systematic,
                                          total_errors)


def test_floor_is_the_order_statistic_when_the_statistical_errors_vanish():
    """With sigma_stat -> 0 the interval is f theta: the smallest f covering 68 of 100 fits
    is the 68th smallest |offset| / theta, for 95 % at 1.96 sigma the 95th / 1.96."""
    rng = np.random.default_rng(3)
    theta = rng.uniform(0.004, 0.012, 100)
    r = rng.standard_t(3, 100) * 0.02  # heavy-tailed relative offsets
    truth = theta * (1 - r)
    tiny = np.full(100, 1e-12)
    s = np.sort(np.abs(r))
    want = max(s[67], s[94] / 1.96)
    got = calibrate_fraction(truth, theta, tiny, tiny, tol=1e-9)
    assert got == pytest.approx(want, rel=1e-6)
    # one level at a time (the shipped f and f95)
    assert calibrate_fraction(truth, theta, tiny, tiny, levels=((0.68, 1.0),), tol=1e-9) == pytest.approx(s[67], rel=1e-6)
    assert calibrate_fraction(truth, theta, tiny, tiny, levels=((0.95, 1.96),), tol=1e-9) == pytest.approx(s[94] / 1.96,
                                                                                                           rel=1e-6)
    em, ep = total_errors(theta, tiny, tiny, got)
    assert coverage(truth, theta, em, ep, 1.0) >= 0.68 and coverage(truth, theta, em, ep, 1.96) >= 0.95


def test_no_floor_where_the_errors_already_cover():
    rng = np.random.default_rng(4)
    theta = np.full(400, 0.01)
    sig = np.full(400, 1e-4)
    truth = theta + rng.normal(0, 0.5e-4, 400)  # errors twice the scatter
    assert calibrate_fraction(truth, theta, sig, sig) == 0.0


def test_coverage_uses_the_side_towards_the_truth():
    # fit above the truth: err_minus is the side that counts
    assert coverage([1.0], [1.5], [0.6], [0.1]) == 1.0
    assert coverage([1.0], [1.5], [0.1], [0.6]) == 0.0


def test_the_shipped_calibration_is_what_its_script_wrote():
    if not SYSTEMATIC_FILE.exists():
        pytest.skip("no calibration shipped (benchmarks/calibrate_source_systematic.py writes it)")
    raw = json.loads(SYSTEMATIC_FILE.read_text())
    sy = load_systematic("auto")
    assert sy.fraction == raw["auto"]["fraction"] and 0 < sy.fraction < 0.5 and sy.fraction95 == raw["auto"]["fraction95"]
    assert sy.n_images >= 24 and sy.coverage68 >= 0.68 and sy.coverage95 >= 0.95
    assert sy.written_by == "benchmarks/calibrate_source_systematic.py"
    assert load_systematic("shapelets") is None
