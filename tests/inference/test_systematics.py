"""The calibrated systematic factors on theta_E's errors (nsmass.inference.systematics) against the
order statistics it must reproduce, and the shipped calibration against its own record."""

import json

import numpy as np
import pytest

from nsmass.inference.systematics import (SNR_MARGIN, SYSTEMATIC_FILE, FluxSystematic, SourceSystematic,
                                          calibrate_floor, calibrate_flux, calibrate_hybrid, calibrate_scale,
                                          calibrate_shift, calibrated_centre, coverage, from_dict, image_snr,
                                          load_systematic, total_errors)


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
    assert sy.scale == raw["auto"]["scale"] and 1 <= sy.scale < 5 and sy.scale95 == raw["auto"]["scale95"]
    assert sy.floor == raw["auto"].get("floor", 0.0) and 0 <= sy.floor < 0.2 and 0 <= sy.floor95 < 0.2
    strata = raw["auto"].get("strata", [])
    assert sum(st["n"] for st in strata) in (0, sy.n_images)
    assert sorted(sd for st in strata for sd in st["seeds"]) in ([], sorted(sy.seeds))
    assert sy.n_images >= 24 and sy.coverage68 >= 0.68 and sy.coverage95 >= 0.95
    assert sy.written_by == "benchmarks/calibrate_source_systematic.py"
    assert sy.snr_range == tuple(raw["auto"]["snr_range"]) and 0 < sy.snr_range[0] <= sy.snr_range[1]
    assert load_systematic("shapelets") is None
    lf = raw["auto"].get("lens_flux")
    if lf is not None:  # the lens light's factors, from every run's images with a lens light
        assert sy.lens_flux == FluxSystematic(**{**lf, "seeds": tuple(lf["seeds"])})
        assert set(sy.seeds) <= set(sy.lens_flux.seeds) and sy.lens_flux.n_images >= 24
        assert 1.96 * sy.lens_flux.scale95 >= sy.lens_flux.scale > 0
        assert sy.lens_flux.coverage68 >= 0.68 and sy.lens_flux.coverage95 >= 0.95


def test_the_flux_factors_recover_the_shift_and_scale_they_were_drawn_with():
    """Lens fluxes whose true errors are 1.6 x the reported ones and which lie 0.4 reported errors
    low: the shift is the median pull (0.4, to the median's sampling error), the scale the
    order statistic of the centred |pulls| (1.6 x 0.994, Gaussian's 68th percentile of |z|; 95 %:
    1.6 x 1.96), and the intervals cover the drawn shares on fresh draws to binomial 3 sigma."""
    rng = np.random.default_rng(8)

    def draw(n):
        err = rng.uniform(2e3, 4e3, n)
        return np.full(n, 3e4), 3e4 + err * (1.6 * rng.normal(size=n) - 0.4), err

    t, f, e = draw(4000)
    fs = calibrate_flux(t, f, e, seeds=(1, 2))
    se = 1.6 * 1.2533 / np.sqrt(4000)  # the median's standard error
    assert fs.shift == pytest.approx(0.4, abs=3 * se) and fs.seeds == (1, 2) and fs.n_images == 4000
    assert fs.scale == pytest.approx(1.6 * 0.9945, rel=0.04) and fs.scale95 == pytest.approx(1.6, rel=0.05)
    assert fs.coverage68 == pytest.approx(0.68, abs=1e-3) and fs.coverage95 == pytest.approx(0.95, abs=1e-3)
    t, f, e = draw(4000)
    iv = [fs.intervals(a, b) for a, b in zip(f, e)]
    for key, share in (("lens_flux_interval68", 0.68), ("lens_flux_interval95", 0.95)):
        got = np.mean([i[key][0] <= x <= i[key][1] for i, x in zip(iv, t)])
        assert got == pytest.approx(share, abs=3 * np.sqrt(share * (1 - share) / 4000))
    one = fs.intervals(3e4, 2e3)
    c = 3e4 + fs.shift * 2e3
    assert one["lens_flux_calibrated"] == pytest.approx(c) and one["lens_flux_err_total"] == pytest.approx(fs.scale * 2e3)
    assert one["lens_flux_interval95"] == pytest.approx([c - 1.96 * fs.scale95 * 2e3, c + 1.96 * fs.scale95 * 2e3])
    with pytest.raises(ValueError, match="finite error > 0"):
        calibrate_flux(t[:3], f[:3], np.array([1.0, 0.0, 1.0]))


def test_image_snr_and_the_warning_outside_the_calibrated_range(tmp_path):
    """``image_snr`` is sum(image) / sqrt(sum(variance)) over the pixels with a finite positive
    variance (by hand on a 3 x 3 image with one bad pixel); the warning fires only above
    SNR_MARGIN x the calibration's largest S/N or below its smallest / SNR_MARGIN, and a file
    without ``snr_range`` warns never."""
    img = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]])
    var = np.array([[1.0, 1.0, 2.0], [2.0, 3.0, 3.0], [4.0, 4.0, 0.0]])  # the last pixel masked
    assert image_snr(img, var) == pytest.approx(36.0 / np.sqrt(20.0), rel=1e-15)
    sy = SourceSystematic("auto", 1.8, 1.6, 64, (0, 1), 0.69, 0.95, "test", (490.0, 500.0))
    assert sy.snr_problem(SNR_MARGIN * 500.0) is None and sy.snr_problem(490.0 / SNR_MARGIN) is None
    msg = sy.snr_problem(SNR_MARGIN * 500.0 * 1.01)
    assert "S/N (631" in msg and "above the 490-500" in msg and "untested" in msg
    msg = sy.snr_problem(490.0 / SNR_MARGIN * 0.99)
    assert "S/N (388" in msg and "below the 490-500" in msg and "untested" in msg
    old = SourceSystematic("auto", 1.8, 1.6, 64, (0, 1), 0.69, 0.95, "test")
    assert old.snr_problem(1e6) is None
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"auto": {k: v for k, v in sy.to_dict().items() if k not in ("rule", "model")}}))
    assert load_systematic("auto", path) == sy


def _stratum(rng, n, rel_sigma, s0, f0):
    """``n`` fits at theta ~ U(4, 12) mas with errors ``rel_sigma`` theta (each side drawn
    within 20 % of it), offset from the truth by N(0, hypot(s0 sigma, f0 theta))."""
    theta = rng.uniform(0.004, 0.012, n)
    em, ep = (rel_sigma * theta * rng.uniform(0.8, 1.2, n) for _ in range(2))
    sd = np.hypot(s0 * 0.5 * (em + ep), f0 * theta)
    return theta - rng.normal(0.0, 1.0, n) * sd, theta, em, ep


def test_hybrid_recovers_the_scale_and_floor_it_was_drawn_with():
    """Gaussian offsets of sd hypot(1.6 sigma, 0.02 theta) in three strata of S/N (sigma/theta
    0.1, 0.02, 0.005: the scale dominates, both, the floor dominates): calibrate_hybrid finds
    s and f to within the sampling of 3 x 3000 fits, the pooled 68 % coverage is exact and every
    stratum's is within 2 %.  A scale alone fitted to the same fits under-covers the brightest
    stratum, a floor alone the faintest."""
    rng = np.random.default_rng(12)
    strata = [_stratum(rng, 3000, r, 1.6, 0.02) for r in (0.1, 0.02, 0.005)]
    # the sides are not symmetric about the offset's sd, so the exact share-quantile of |z| is not
    # 0.994; the recovery bound (5 %) holds both that and the sampling
    s, f, cov = calibrate_hybrid(strata, 0.68, 1.0)
    print(f"s = {s:.4f}, f = {f:.5f}, coverages {cov}")
    assert s == pytest.approx(1.6, rel=0.05) and f == pytest.approx(0.02, rel=0.05)
    assert all(abs(c - 0.68) < 0.02 for c in cov)
    t, th, em, ep = (np.concatenate(v) for v in zip(*strata))
    assert coverage(t, th, *total_errors(em, ep, s, f, th)) == pytest.approx(0.68, abs=1 / t.size)
    s_alone = calibrate_scale(t, th, em, ep, ((0.68, 1.0),))
    bright, faint = strata[2], strata[0]
    assert coverage(*bright[:2], s_alone * bright[2], s_alone * bright[3]) < 0.55
    f_alone = np.percentile(np.abs(th - t) / th, 68)
    assert coverage(*faint[:2], f_alone * faint[1], f_alone * faint[1]) < 0.55


def test_the_95_interval_calibrated_to_hold_the_68_does_at_every_sigma_over_theta():
    """Offsets of sd hypot(1.6 sigma, 0.02 theta) in strata of sigma/theta 0.1, 0.02, 0.003, 12 %
    of every stratum's replaced by outliers of sd 10 sigma, the brightest stratum's core cut at
    1.05 sd: the 95 % tail is the outliers' (a scale), the 68 % core needs the floor.  Calibrated
    apart, the 95 % floor falls below the 68 %'s / 1.96 and the 95 % interval is the narrower one
    at small sigma/theta (what the real-galaxy runs gave); with ``holds`` it is no narrower at
    any sigma/theta from 1e-5 to 1 and still covers 95 % of the pooled fits to 1 %."""
    rng = np.random.default_rng(14)
    strata = []
    for r in (0.1, 0.02, 0.003):
        t, th, em, ep = _stratum(rng, 1500, r, 1.6, 0.02)
        if r == 0.003:
            sd = np.hypot(1.6 * 0.5 * (em + ep), 0.02 * th)
            t = th - np.clip((th - t) / sd, -1.05, 1.05) * sd
        out = rng.random(th.size) < 0.12
        strata.append((np.where(out, th - 10.0 * 0.5 * (em + ep) * rng.normal(size=th.size), t), th, em, ep))
    s68, f68, _ = calibrate_hybrid(strata, 0.68, 1.0)
    rel = np.geomspace(1e-5, 1.0, 200)  # sigma / theta

    def narrower(s95, f95):
        return np.any(1.96 * np.hypot(s95 * rel, f95) < np.hypot(s68 * rel, f68) * (1 - 1e-12))

    assert narrower(*calibrate_hybrid(strata, 0.95, 1.96)[:2])  # the crossing the constraint is for
    s95, f95, _ = calibrate_hybrid(strata, 0.95, 1.96, holds=(s68, f68, 1.0))
    assert not narrower(s95, f95) and 1.96 * s95 >= s68 and 1.96 * f95 >= f68
    t, th, em, ep = (np.concatenate(v) for v in zip(*strata))
    assert coverage(t, th, *total_errors(em, ep, s95, f95, th), 1.96) == pytest.approx(0.95, abs=0.01)


def test_the_shipped_95_interval_holds_the_68_at_every_sigma_over_theta():
    sy = load_systematic("auto")
    if sy is None:
        pytest.skip("no calibration shipped (benchmarks/calibrate_source_systematic.py writes it)")
    for rel in np.geomspace(1e-5, 1.0, 60):  # sigma_stat / theta_E
        iv = sy.intervals(1.0, rel, rel)
        assert iv["interval95"][0] <= iv["interval68"][0] and iv["interval95"][1] >= iv["interval68"][1], rel


def test_the_shift_is_the_median_pull_and_centres_the_intervals():
    """Fits low by 0.5 sigma on average (offsets N(-0.5, 1.5) sigma, sigma the mean of the two
    sides): calibrate_shift gives +0.5 to the sampling of 4000 fits (the median of a Gaussian:
    1.25 sd / sqrt(n) = 0.03), the centre is theta + b sigma, the shifted fits' median pull is 0
    by construction, and ``intervals`` centres both intervals there; a fit without errors is not
    moved."""
    rng = np.random.default_rng(15)
    th = rng.uniform(0.004, 0.012, 4000)
    em, ep = 0.02 * th * rng.uniform(0.8, 1.2, th.size), 0.02 * th * rng.uniform(0.8, 1.2, th.size)
    sig = 0.5 * (em + ep)
    t = th + sig * (0.5 - 1.5 * rng.standard_normal(th.size))  # the truth above the fit: the fit lies low
    b = calibrate_shift(t, th, em, ep)
    assert b == pytest.approx(0.5, abs=3 * 1.25 * 1.5 / np.sqrt(th.size))
    c = calibrated_centre(th, em, ep, b)
    np.testing.assert_allclose(c, th + b * sig, rtol=1e-15)
    assert abs(np.median((t - c) / sig)) < 1e-12
    assert calibrated_centre(0.01, np.nan, 2e-4, b) == pytest.approx(0.01 + b * 2e-4, rel=1e-15)
    assert calibrated_centre(0.01, np.nan, np.nan, b) == 0.01
    sy = SourceSystematic("auto", 1.5, 1.4, 64, (0, 1), 0.69, 0.95, "test", (100.0, 2000.0), 0.02, 0.015, 0.5)
    iv = sy.intervals(0.01, 1e-4, 3e-4)
    assert iv["theta_e_calibrated"] == pytest.approx(0.0101, rel=1e-12)
    assert iv["interval68"][0] == pytest.approx(0.0101 - np.hypot(1.5e-4, 0.02 * 0.0101), rel=1e-12)
    assert iv["interval95"][1] == pytest.approx(0.0101 + 1.96 * np.hypot(1.4 * 3e-4, 0.015 * 0.0101), rel=1e-12)
    assert from_dict("auto", sy.to_dict()) == sy
    older = {k: v for k, v in sy.to_dict().items() if k != "shift"}  # a file written before the shift
    assert from_dict("auto", older).shift == 0.0


def test_one_stratum_gets_the_scale_alone():
    rng = np.random.default_rng(13)
    t, th, em, ep = _stratum(rng, 500, 0.02, 1.5, 0.01)
    s, f, cov = calibrate_hybrid([(t, th, em, ep)], 0.95, 1.96)
    assert f == 0.0 and s == calibrate_scale(t, th, em, ep, ((0.95, 1.96),)) and cov[0] >= 0.95


def test_the_floor_enters_the_intervals_in_quadrature():
    """``intervals``: each side hypot(s sigma, f theta), the 95 % one 1.96 hypot(s95 sigma, f95 theta)."""
    sy = SourceSystematic("auto", 1.5, 1.4, 64, (0, 1), 0.69, 0.95, "test", (100.0, 2000.0), 0.02, 0.015)
    iv = sy.intervals(0.01, 1e-4, 2e-4)
    assert iv["err_minus_total"] == pytest.approx(np.sqrt((1.5e-4) ** 2 + (2e-4) ** 2), rel=1e-12)
    assert iv["err_plus_total"] == pytest.approx(np.sqrt((3e-4) ** 2 + (2e-4) ** 2), rel=1e-12)
    assert iv["interval95"][0] == pytest.approx(0.01 - 1.96 * np.sqrt((1.4e-4) ** 2 + (1.5e-4) ** 2), rel=1e-12)


def test_floor_alone_is_the_order_statistic_of_the_needed_floors():
    """``calibrate_floor``: with hypot(sigma, f theta) the fits cover exactly ceil(share n) / n,
    and a floor a part in 10^6 smaller covers fewer (a bisection on the coverage would land there)."""
    rng = np.random.default_rng(14)
    t, th, em, ep = _stratum(rng, 400, 0.01, 1.0, 0.03)
    for share, k in ((0.68, 1.0), (0.95, 1.96)):
        f = calibrate_floor(t, th, em, ep, share, k)
        tot = total_errors(em, ep, 1.0, f, th)
        assert coverage(t, th, *tot, k) == np.ceil(share * 400) / 400
        assert coverage(t, th, *total_errors(em, ep, 1.0, f * (1 - 1e-6), th), k) < share


def test_intervals_never_reach_below_zero():
    """theta_E's and the lens flux's calibrated intervals are held at 0 from below (issue 45: an
    interval95 below theta_E = 0); above, and where they stay positive, unchanged."""
    sy = SourceSystematic("auto", 1.5, 1.4, 64, (0, 1), 0.69, 0.95, "test", (100.0, 2000.0), 0.016, 0.02, 0.5)
    lo = sy.intervals(0.001, 0.002, 0.002)
    assert lo["interval68"][0] == 0.0 and lo["interval95"][0] == 0.0
    hi = sy.intervals(0.010, 0.0001, 0.0001)
    c, em = hi["theta_e_calibrated"], hi["err_minus_total"]
    assert c - em > 0 and hi["interval68"][0] == pytest.approx(c - em)
    fl = FluxSystematic(0.3, 1.4, 1.3, 10, 0.68, 0.95, 0.5, 0.8).intervals(20.0, 100.0)
    assert fl["lens_flux_interval68"][0] == 0.0 and fl["lens_flux_interval95"][1] == pytest.approx(
        20.0 + 0.3 * 100 + 1.96 * 1.3 * 100)
