"""The calibrated systematic factors on theta_E's errors (nsmass.inference.systematics) against the
order statistics it must reproduce, and the shipped calibration against its own record."""

import json

import numpy as np
import pytest

from nsmass.inference.systematics import (SYSTEMATIC_FILE, calibrate_scale, coverage, load_systematic,
                                          total_errors)


def test_scale_is_the_order_statistic_of_the_pulls():
    """The smallest s covering 68 of 100 fits is the 68th smallest |offset| / sigma; for 95 %
    at 1.96 s sigma the 95th / 1.96 -- and the coverage it gives is exactly that share."""
    rng = np.random.default_rng(3)
    theta = rng.uniform(0.004, 0.012, 100)
    sig_m, sig_p = rng.uniform(1e-4, 3e-4, 100), rng.uniform(1e-4, 3e-4, 100)
    truth = theta - rng.standard_t(3, 100) * 2e-4  # heavy-tailed offsets
    side = np.where(theta > truth, sig_m, sig_p)
    z = np.sort(np.abs(theta - truth) / side)
    assert calibrate_scale(truth, theta, sig_m, sig_p, levels=((0.68, 1.0),)) == pytest.approx(z[67], rel=1e-9)
    s95 = calibrate_scale(truth, theta, sig_m, sig_p, levels=((0.95, 1.96),))
    assert s95 == pytest.approx(z[94] / 1.96, rel=1e-9)
    both = calibrate_scale(truth, theta, sig_m, sig_p)
    assert both == pytest.approx(max(z[67], z[94] / 1.96), rel=1e-9)
    em, ep = total_errors(sig_m, sig_p, z[67] * (1 + 1e-12))
    assert coverage(truth, theta, em, ep, 1.0) == 0.68
    em, ep = total_errors(sig_m, sig_p, s95)
    assert coverage(truth, theta, em, ep, 1.96) == 0.95


def test_scale_below_one_where_the_errors_already_cover():
    rng = np.random.default_rng(4)
    theta = np.full(400, 0.01)
    sig = np.full(400, 1e-4)
    truth = theta + rng.normal(0, 0.5e-4, 400)  # errors twice the scatter: s ~ 0.5
    assert calibrate_scale(truth, theta, sig, sig, levels=((0.68, 1.0),)) == pytest.approx(0.5, rel=0.15)


def test_a_fit_without_errors_is_refused():
    with pytest.raises(ValueError, match="finite errors > 0"):
        calibrate_scale([0.01, 0.01], [0.011, 0.009], [0.0, 1e-4], [1e-4, 1e-4])  # the side towards the truth


def test_coverage_uses_the_side_towards_the_truth():
    # fit above the truth: err_minus is the side that counts
    assert coverage([1.0], [1.5], [0.6], [0.1]) == 1.0
    assert coverage([1.0], [1.5], [0.1], [0.6]) == 0.0


def test_the_shipped_calibration_is_what_its_script_wrote():
    if not SYSTEMATIC_FILE.exists():
        pytest.skip("no calibration shipped (benchmarks/calibrate_source_systematic.py writes it)")
    raw = json.loads(SYSTEMATIC_FILE.read_text())
    sy = load_systematic("auto")
    assert sy.scale == raw["auto"]["scale"] and 1 < sy.scale < 5 and sy.scale95 == raw["auto"]["scale95"]
    assert sy.n_images >= 24 and sy.coverage68 >= 0.68 and sy.coverage95 >= 0.95
    assert sy.written_by == "benchmarks/calibrate_source_systematic.py"
    assert load_systematic("shapelets") is None
