"""The calibrated systematic factors on theta_E's errors (nsmass.inference.systematics) against the
order statistics it must reproduce, and the shipped calibration against its own record."""

import json

import numpy as np
import pytest

from nsmass.inference.systematics import (SNR_MARGIN, SYSTEMATIC_FILE, SourceSystematic, calibrate_scale, coverage,
                                          image_snr, load_systematic, total_errors)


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
    assert sy.snr_range == tuple(raw["auto"]["snr_range"]) and 0 < sy.snr_range[0] <= sy.snr_range[1]
    assert load_systematic("shapelets") is None


def test_image_snr_and_the_warning_above_the_calibrated_range(tmp_path):
    """``image_snr`` is sum(image) / sqrt(sum(variance)) over the pixels with a finite positive
    variance (by hand on a 3 x 3 image with one bad pixel); the warning fires only above
    SNR_MARGIN x the calibration's largest S/N, and a file without ``snr_range`` warns never."""
    img = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]])
    var = np.array([[1.0, 1.0, 2.0], [2.0, 3.0, 3.0], [4.0, 4.0, 0.0]])  # the last pixel masked
    assert image_snr(img, var) == pytest.approx(36.0 / np.sqrt(20.0), rel=1e-15)
    sy = SourceSystematic("auto", 1.8, 1.6, 64, (0, 1), 0.69, 0.95, "test", (490.0, 500.0))
    assert sy.snr_problem(SNR_MARGIN * 500.0) is None and sy.snr_problem(136.0) is None
    msg = sy.snr_problem(SNR_MARGIN * 500.0 * 1.01)
    assert "S/N (631" in msg and "490-500" in msg and "under-covered" in msg
    old = SourceSystematic("auto", 1.8, 1.6, 64, (0, 1), 0.69, 0.95, "test")
    assert old.snr_problem(1e6) is None
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"auto": {k: v for k, v in sy.to_dict().items() if k not in ("rule", "model")}}))
    assert load_systematic("auto", path) == sy
