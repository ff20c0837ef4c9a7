"""``nsmass sample`` / ``summarize`` on tiny settings: the NetCDF contract (variable
names, units, groups), the summary JSON, consistency with the analytic fit, and errors."""

import json

import arviz as az
import numpy as np
import pytest

from nsmass.cli import main
from nsmass.units import mass_from_theta_e

SIM = ["simulate", "--theta-e", "0.006", "--lens-pix", "2.5", "-2.5", "--seed", "2", "--npix", "21",
       "--photons", "1e6"]
TINY = ["--nmax", "4", "--beta", "0.015", "--chains", "2", "--warmup", "100", "--samples", "150", "--no-progress",
        "--ppc-draws", "10"]
CONTRACT = ["--nmax", "4", "--beta", "0.015", "--chains", "2", "--warmup", "60", "--samples", "100", "--no-progress",
            "--ppc-draws", "10"]  # two chains (the contract's chain axis), few draws
ONE_CHAIN = ["--nmax", "4", "--beta", "0.015", "--chains", "1", "--warmup", "60", "--samples", "60", "--no-progress",
             "--ppc-draws", "5"]  # contract checks only


@pytest.fixture(scope="module")
def image(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "sim.fits"
    assert main(SIM + ["--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def telescope_image(tmp_path_factory):
    """Through a telescope: a Gaussian PSF (stored in the file's PSF extension, which
    ``sample`` and ``scan`` then use) and 10^4 photons of light from the lens."""
    out = tmp_path_factory.mktemp("cli") / "tmt.fits"
    assert main(SIM + ["--psf-preset", "gaussian", "--psf-fwhm", "0.008", "--lens-flux", "1e4", "--radec", "150.1",
                       "2.2", "--pa-deg", "20", "--date-obs", "2026-05-04T03:00:00", "--out", str(out)]) == 0
    return out


def test_sample_writes_the_contract_and_summarize_reads_it(telescope_image, tmp_path, capsys):
    """The NetCDF contract, through the telescope: ``lens_flux`` [photons] in the posterior,
    the PSF and lens light in the stored spec."""
    image = telescope_image
    post = tmp_path / "post.nc"
    assert main(["sample", str(image), "--lens-pix", "2.5", "-2.5", "--lens-err", "0.2pix", "--lens-light", "point",
                 "--parallax-mas", "6.25", "--parallax-err-mas", "0.3", "--out", str(post)] + CONTRACT) == 0
    printed = capsys.readouterr().out
    idata = az.from_netcdf(post)
    # the posterior-predictive p-value, recomputed from the stored groups, printed and kept
    from nsmass.inference.diagnostics import ppc_pvalue

    pv = json.loads(idata.posterior.attrs["nsmass_ppc_pvalue"])
    assert pv == ppc_pvalue(idata) and 0.0 <= pv <= 1.0
    assert "posterior-predictive p-value (chi^2 discrepancy, " in printed and f"{pv:.3f}" in printed
    for group in ("posterior", "sample_stats", "observed_data", "posterior_predictive", "constant_data"):
        assert group in idata.groups()
    p = idata.posterior
    for name in ("theta_e", "mass", "distance", "lens_x", "lens_y", "parallax", "coef", "lens_flux"):
        assert name in p.data_vars
    assert p.sizes["chain"] == 2 and p.sizes["draw"] == 100 and p.sizes["shapelet"] == 25 and int(p["n1"][7]) == 1 and int(p["n2"][7]) == 2
    np.testing.assert_allclose(p["distance"], 1000.0 / p["parallax"], rtol=1e-12)
    np.testing.assert_allclose(p["mass"], mass_from_theta_e(p["theta_e"].values, p["distance"].values), rtol=1e-10)
    assert idata.observed_data["counts"].shape == (21, 21)
    assert idata.posterior_predictive["counts"].shape[-2:] == (21, 21)
    spec = json.loads(p.attrs["nsmass_spec"])
    assert spec["lens"]["sigma_pix"] == 0.2
    assert spec["lens_light"] == "point" and spec["psf"].startswith("gaussian")
    assert "pixels from the central pixel" in p.attrs["units"] and "lens_flux photons" in p.attrs["units"]
    # the frame's sky position of the lens prior and its epoch travel into the attributes
    from nsmass.observation.io import read_fits
    from nsmass.observation.sky import offset_to_radec

    want = offset_to_radec(read_fits(image).wcs, (21, 21), 2.5, -2.5)
    ra, dec = (float(v) for v in p.attrs["nsmass_lens_radec_deg"].split())
    assert (ra, dec) == pytest.approx((want.ra.deg, want.dec.deg), abs=1e-9)
    assert p.attrs["nsmass_epoch_utc"] == "2026-05-04T03:00:00.000"
    assert p.attrs["nsmass_distance_prior"] == "parallax 6.25 +- 0.3 mas (command line)"
    # the posterior theta_E and flux agree with the analytic best fit of the same image (the
    # same PSF, from the file) at the prior lens position; freeing the lens (0.2 pix) can only
    # widen theta_E (up to the MC error of 2 x 100 draws)
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(image), "--lens-pix", "2.5", "-2.5", "--grid", "0.003", "0.009", "7", "--nmax", "4",
                 "--beta", "0.015", "--lens-light", "point", "--json"]) == 0
    best = json.loads(capsys.readouterr().out)["best"]
    t = p["theta_e"].values
    assert abs(t.mean() - best["theta_e"]) < 1.5 * t.std()
    assert t.std() > 0.8 * best["sigma_laplace"]
    f = p["lens_flux"].values
    assert abs(f.mean() - best["lens_flux"]) < 1.5 * max(f.std(), best["lens_flux_err"])

    plots = tmp_path / "plots"
    assert main(["summarize", str(post), "--json", "--plots", str(plots)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["variables"]) >= {"theta_e", "mass", "distance", "lens_x", "lens_y", "lens_flux"}
    row = out["variables"]["theta_e"]
    for key in ("mean", "sd", "hdi_2.5%", "hdi_16%", "hdi_84%", "hdi_97.5%", "ess_bulk", "ess_tail", "r_hat",
                "mcse_mean", "mcse_sd"):
        assert key in row
    assert row["mean"] == pytest.approx(float(t.mean()), rel=1e-12)
    assert out["chains"] == 2 and out["draws"] == 100
    # the ESS warnings are exactly the rows below 100 per chain (2 chains: 200)
    low = {name for name, r in out["variables"].items() if not r["fixed"] and r["ess_bulk"] < 200}
    warned = {w.split(":")[0] for w in out["warnings"] if "bulk ESS" in w}
    assert warned == low
    for name in ("trace", "posterior", "pair", "energy", "residuals"):
        assert (plots / f"{name}.png").stat().st_size > 1000


def test_collapsed_model_from_the_cli(image, tmp_path, capsys):
    post = tmp_path / "c.nc"
    assert main(["sample", str(image), "--lens-pix", "2.5", "-2.5", "--distance-pc", "1700", "--distance-err",
                 "340pc", "--distance-kind", "lognormal", "--model", "collapsed", "--out", str(post)] + ONE_CHAIN) == 0
    capsys.readouterr()
    p = az.from_netcdf(post).posterior
    assert "coef" not in p.data_vars and float(np.ptp(p["lens_x"].values)) == 0.0
    assert json.loads(p.attrs["nsmass_spec"])["distance"] == {"kind": "lognormal", "value": 1700.0, "error": 0.2}


def test_full_model_with_the_evidence_source_samples_its_hyperparameters(image, tmp_path, capsys):
    """``sample --source auto --model full`` (``--nmax``, ``--beta`` given: held, the prior's
    hyperparameters chosen by the evidence): the order law's amplitude and decay are sampled
    (the posterior holds them, inside the hyperprior stated on stderr and in nsmass_source);
    that they are the quadrature posterior's is tests/inference/test_nuts.py's.  Several
    frames with --source auto are refused (the evidence chooses on one frame)."""
    from nsmass.observation.io import write_fits

    post = tmp_path / "h.nc"
    assert main(["sample", str(image), "--lens-pix", "2.5", "-2.5", "--distance-pc", "1700", "--distance-err",
                 "340pc", "--source", "auto", "--theta-e-max", "0.012", "--out", str(post)] + ONE_CHAIN) == 0
    err = capsys.readouterr().err
    assert "hyperparameters are sampled: ln amplitude ~ U(" in err
    p = az.from_netcdf(post).posterior
    src = json.loads(p.attrs["nsmass_source"])
    hyper = src["hyperparameters"]
    assert hyper["treatment"] == "sampled (full model)" and (src["nmax"], src["beta"]) == (4, pytest.approx(0.015))
    assert p.sizes["shapelet"] == 15  # triangular: n1 + n2 <= 4
    assert json.loads(p.attrs["nsmass_spec"])["coef_hyperprior"]["decay"] == hyper["decay"]
    _, ulo, uhi = hyper["log_amplitude"]
    u, dec = p["source_log_amplitude"].values, p["source_decay"].values
    assert ulo < u.min() and u.max() < uhi and hyper["decay"][1] < dec.min() and dec.max() < hyper["decay"][2]
    assert uhi - ulo == pytest.approx(6.0) and float(np.ptp(dec)) > 0  # +-3 e-folds; the decay moves
    other = tmp_path / "other.fits"
    write_fits(other, np.random.default_rng(0).normal(0, 10, (21, 21)), np.full((21, 21), 100.0), 0.004)
    assert main(["sample", str(image), str(other), "--lens-pix", "2.5", "-2.5", "--source", "auto", "--out",
                 str(tmp_path / "x.nc")] + ONE_CHAIN) == 2
    assert "chooses the source on one frame" in capsys.readouterr().err


@pytest.mark.parametrize("extra, message", [
    (["--parallax-mas", "-1", "--parallax-err-mas", "0.5"], "non-positive parallax"),
    (["--distance-pc", "160", "--distance-err", "0pc"], "distance error"),
    (["--distance-pc", "-160", "--distance-err", "10pc"], "distance must be finite and > 0"),
    (["--distance-pc", "160"], "needs --distance-err"),
])
def test_bad_priors_exit_2_with_a_message(image, tmp_path, capsys, extra, message):
    assert main(["sample", str(image), "--lens-pix", "2.5", "-2.5", "--out", str(tmp_path / "x.nc")] + extra + TINY) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.nc").exists()


def test_lens_prior_outside_the_field_is_refused(image, tmp_path, capsys):
    assert main(["sample", str(image), "--lens-pix", "30", "0.5", "--lens-err", "1pix", "--distance-pc", "160",
                 "--distance-err", "16pc", "--out", str(tmp_path / "x.nc")] + TINY) == 2
    assert "outside the 21x21 field" in capsys.readouterr().err


def test_poisson_needs_the_sky(tmp_path, capsys):
    from nsmass.observation.io import write_fits

    rng = np.random.default_rng(0)
    img = rng.normal(0, 10, (21, 21))
    path = tmp_path / "nosky.fits"
    write_fits(path, img, np.full((21, 21), 100.0), 0.004)
    assert main(["sample", str(path), "--lens-pix", "2.5", "-2.5", "--distance-pc", "160", "--distance-err", "16pc",
                 "--out", str(tmp_path / "x.nc")] + TINY) == 2
    assert "--sky" in capsys.readouterr().err


def test_summarize_missing_file(tmp_path, capsys):
    assert main(["summarize", str(tmp_path / "none.nc")]) == 2
    assert "no such posterior file" in capsys.readouterr().err


def test_sample_with_the_evidence_source_agrees_with_scan(image, tmp_path, capsys):
    """``sample --source auto``: the basis and order-law prior that scan's default chooses,
    held fixed while NUTS samples (collapsed model); the choice travels into the NetCDF and
    the posterior theta_E agrees with scan's analytic best fit of the same model."""
    from nsmass.inference.source import NMAX_LADDER

    post = tmp_path / "auto.nc"
    short = ["--chains", "1", "--warmup", "100", "--samples", "150", "--no-progress", "--ppc-draws", "5"]
    assert main(["sample", str(image), "--lens-pix", "2.5", "-2.5", "--distance-pc", "1700", "--distance-err",
                 "340pc", "--model", "collapsed", "--source", "auto", "--theta-e-max", "0.012", "--out", str(post)]
                + short) == 0
    err = capsys.readouterr().err
    assert "nsmass sample: source: shapelets with an order-law prior" in err
    p = az.from_netcdf(post).posterior
    src = json.loads(p.attrs["nsmass_source"])
    assert src["source"] == "shapelets-prior" and src["nmax"] in NMAX_LADDER
    assert json.loads(p.attrs["nsmass_spec"])["basis"]["n_max"] == src["nmax"]
    assert main(["scan", str(image), "--lens-pix", "2.5", "-2.5", "--grid", "0.002", "0.012", "11", "--nmax",
                 str(src["nmax"]), "--beta", repr(src["beta"]), "--json", "--no-progress"]) == 0
    best = json.loads(capsys.readouterr().out)["best"]
    t = p["theta_e"].values
    assert abs(t.mean() - best["theta_e"]) < 0.5 * best["sigma_laplace"] + 2 * t.std() / np.sqrt(50)
    # summarize folds the shipped source systematic in: theta_E's draws stretched about their
    # median by hypot(s sigma, f theta) / sigma (s95, f95 for the 95 % interval) and moved to the
    # centre median + shift sigma, so its percentiles are the posterior's, stretched and moved
    from nsmass.inference.systematics import load_systematic

    assert main(["summarize", str(post), "--json"]) == 0
    sy_out = json.loads(capsys.readouterr().out)["with_source_systematic"]
    sy = load_systematic("auto")
    if sy is None:
        assert sy_out is None
    else:
        q = sy_out["intervals"]["theta_e"]
        med = np.median(t)
        sig = 0.5 * (np.percentile(t, 84) - np.percentile(t, 16))
        c = med + sy.shift * sig  # the calibrated centre
        r68, r95 = (np.hypot(s * sig, f * c) / sig for s, f in ((sy.scale, sy.floor), (sy.scale95, sy.floor95)))
        for key, r, pct in (("p16", r68, 16), ("p84", r68, 84), ("p2.5", r95, 2.5),
                            ("p97.5", r95, 97.5)):  # (the stretch is monotone: percentiles map exactly)
            assert q[key] == pytest.approx(c + r * (np.percentile(t, pct) - med), rel=1e-9)
        m = sy_out["intervals"]["mass"]
        assert m["p16"] < np.median(p["mass"].values) < m["p84"]
        # the image's total-flux S/N, stored with the factors (by hand from the file): not warned here
        from nsmass.observation.io import read_fits

        d = read_fits(image)
        assert sy_out["snr"] == pytest.approx(np.sum(d.image) / np.sqrt(np.sum(d.variance)), rel=1e-12)
        assert sy_out["snr_problem"] is None
    assert t.std() == pytest.approx(best["sigma_laplace"], rel=0.3)
    assert main(["sample", str(image), "--lens-pix", "2.5", "-2.5", "--distance-pc", "1700", "--distance-err",
                 "340pc", "--source", "auto", "--coef-sigma", "3", "--out", str(tmp_path / "x.nc")] + short) == 2
    assert "--source shapelets with --coef-sigma" in capsys.readouterr().err


def test_summarize_reads_the_factors_and_the_floor_of_earlier_files():
    """``with_source_systematic`` from the stored attribute: the scale stretches theta_E's draws
    about their median (the mass's by the ratio squared), with a floor by hypot(s sigma, f theta) / sigma;
    a file from before the scale, with a
    ``fraction`` floor, gets theta_E (1 + f z) -- on normal draws of sd s, hypot(s, f theta)."""
    from nsmass.cli.bayes import _with_source_systematic

    rng = np.random.default_rng(8)
    t = 0.01 + 2e-4 * rng.standard_normal((2, 4000))
    mass = 0.5 * (t / 0.01) ** 2 * rng.uniform(0.9, 1.1, t.shape)
    idata = az.from_dict(posterior={"theta_e": t, "mass": mass})
    idata.posterior.attrs["nsmass_source_systematic"] = json.dumps({"scale": 2.0, "scale95": 1.5, "n_images": 64})
    q = _with_source_systematic(idata)["intervals"]
    med = np.median(t)
    assert q["theta_e"]["p84"] - med == pytest.approx(2.0 * (np.percentile(t, 84) - med), rel=1e-9)
    assert med - q["theta_e"]["p2.5"] == pytest.approx(1.5 * (med - np.percentile(t, 2.5)), rel=1e-9)
    stretched = mass * ((med + 2.0 * (t - med)) / t) ** 2
    assert q["mass"]["p16"] == pytest.approx(np.percentile(stretched, 16), rel=1e-9)
    # with a floor: the 68 % half-width is hypot(s sigma, f theta_E), the 95 % one 1.96 hypot(s95 sigma, f95 theta_E)
    idata.posterior.attrs["nsmass_source_systematic"] = json.dumps({"scale": 1.5, "scale95": 1.4, "floor": 0.03,
                                                                     "floor95": 0.02, "n_images": 64})
    q = _with_source_systematic(idata)["intervals"]["theta_e"]
    assert 0.5 * (q["p84"] - q["p16"]) == pytest.approx(np.hypot(1.5 * 2e-4, 0.03 * 0.01), rel=0.02)
    assert 0.5 * (q["p97.5"] - q["p2.5"]) == pytest.approx(1.96 * np.hypot(1.4 * 2e-4, 0.02 * 0.01), rel=0.03)
    idata.posterior.attrs["nsmass_source_systematic"] = json.dumps({"fraction": 0.03, "fraction95": 0.04,
                                                                     "n_images": 64})
    q = _with_source_systematic(idata)["intervals"]["theta_e"]
    assert 0.5 * (q["p84"] - q["p16"]) == pytest.approx(np.hypot(2e-4, 0.03 * 0.01), rel=0.05)
    # the lens flux's factors: its draws' median + shift sigma, their spread about it x scale (scale95)
    flux = 2e4 + 1e3 * rng.standard_normal(t.shape)
    idata = az.from_dict(posterior={"theta_e": t, "lens_flux": flux})
    idata.posterior.attrs["nsmass_source_systematic"] = json.dumps(
        {"scale": 1.0, "scale95": 1.0, "n_images": 64, "lens_flux": {"shift": 0.3, "scale": 1.5, "scale95": 1.4}})
    q = _with_source_systematic(idata)["intervals"]["lens_flux"]
    med, sig = np.median(flux), 0.5 * (np.percentile(flux, 84) - np.percentile(flux, 16))
    assert q["median"] == pytest.approx(med + 0.3 * sig, rel=1e-9)
    assert q["p84"] - q["median"] == pytest.approx(1.5 * (np.percentile(flux, 84) - med), rel=1e-9)
    assert q["median"] - q["p2.5"] == pytest.approx(1.4 * (med - np.percentile(flux, 2.5)), rel=1e-9)


def test_summarize_repeats_the_stored_snr_warning(tmp_path, capsys):
    """A posterior whose image was brighter than the source systematic's calibration
    (``snr_problem`` stored by ``sample``) is warned again by ``summarize``."""
    rng = np.random.default_rng(9)
    t = 0.01 + 2e-4 * rng.standard_normal((2, 200))
    idata = az.from_dict(posterior={"theta_e": t}, sample_stats={"diverging": np.zeros((2, 200), bool)})
    problem = "this image's S/N (2000: its total flux over its noise) is above the 491-498 ..."
    idata.posterior.attrs["nsmass_source_systematic"] = json.dumps({"scale": 2.0, "scale95": 1.5, "n_images": 64,
                                                                     "snr": 2000.0, "snr_problem": problem})
    path = tmp_path / "p.nc"
    idata.to_netcdf(path)
    assert main(["summarize", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert f"source systematic: {problem}" in out["warnings"]
