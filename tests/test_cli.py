"""The CLI on tiny settings: contracts (flags, JSON keys, FITS layout) and error exits."""

import json

import numpy as np
import pytest
from astropy.io import fits

from nsmass.cli import main

TINY = ["--npix", "21", "--photons", "2e6"]


def run_json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_simulate_then_scan(tmp_path, capsys):
    out = tmp_path / "sim.fits"
    assert main(["simulate", "--theta-e", "0.005", "--lens-pix", "2.5", "-2.5", "--seed", "1", "--out", str(out)] + TINY) == 0
    with fits.open(out) as h:
        assert h["IMAGE"].data.shape == (21, 21) and h["IMAGE"].header["PIXSCALE"] == 0.004
        assert h[0].header["TRUE_TE"] == 0.005 and "VARIANCE" in h
        # the paper's noise model: VARIANCE = raw counts = image + sky
        np.testing.assert_allclose(h["VARIANCE"].data, h["IMAGE"].data + h[0].header["SKYPIX"])
    capsys.readouterr()
    res = run_json(capsys, ["scan", "--source", "shapelets", "--method", "fast", str(out), "--lens-pix", "2.5", "-2.5", "--grid", "0.002", "0.01", "5",
                            "--nmax", "6", "--beta", "0.02", "--json"])
    assert set(res) >= {"theta_e", "neg2lnl", "chi2", "best"}
    assert set(res["best"]) >= {"theta_e", "err_minus", "err_plus", "neg2lnl", "chi2", "dof"}
    assert len(res["theta_e"]) == len(res["neg2lnl"]) == len(res["chi2"]) == 5
    assert res["best"]["dof"] == 21 * 21 - (49 + 1)
    # the best fit is the minimum of the curve, not above any scanned point
    assert res["best"]["neg2lnl"] <= min(res["neg2lnl"]) + 1e-9
    assert 0.002 <= res["best"]["theta_e"] <= 0.01


def test_mc_json_keys_and_realisations_are_the_documented_draws(capsys):
    """Realisation i is Poisson(model + sky) drawn with fold_in(PRNGKey(seed), i): refit
    realisation 2 independently (simulator + best fit) and compare."""
    import jax

    from nsmass.observation.exposure import ImageData
    from nsmass.inference.fit import LensLikelihood
    from nsmass.model.pixels import PixelGrid
    from nsmass.model.shapelets import ShapeletBasis
    from nsmass.model.simulate import SimulationConfig, simulate

    res = run_json(capsys, ["mc", "--theta-e", "0.006", "--lens-pix", "2.5", "-2.5", "--realizations", "3",
                            "--seed", "7", "--nmax", "5", "--beta", "0.02", "--json", "--no-progress"] + TINY)
    assert set(res) >= {"median", "err_minus", "err_plus", "std", "n", "best", "at_bracket_edge", "bias", "warnings"}
    assert res["n"] == 3 and len(res["best"]) == 3
    cfg = SimulationConfig(theta_e=0.006, lens_pix=(2.5, -2.5), grid=PixelGrid(21, 21, 0.004), photons=2e6)
    obs = simulate(cfg, jax.random.fold_in(jax.random.PRNGKey(7), 2))
    fit = LensLikelihood(ImageData.from_observation(obs), ShapeletBasis(0.02, 5), (2.5, -2.5)).best_fit(0.003, 0.009)
    assert res["best"][2] == pytest.approx(fit.theta_e, abs=0.02 * fit.sigma_laplace)


def test_campaign_checks_flag_bias_and_bracket_edges():
    from types import SimpleNamespace

    from nsmass.cli.fitting import campaign_checks

    rng = np.random.default_rng(0)
    unbiased = SimpleNamespace(best=rng.normal(0.005, 2e-4, 200))
    checks, warns = campaign_checks(unbiased, 0.005, 0.0025, 0.0075)
    assert warns == [] and checks["at_bracket_edge"] == 0
    biased = SimpleNamespace(best=np.clip(rng.normal(0.00615, 2e-5, 200), 0.0025, 0.0075))  # +23 %, tiny scatter
    checks, warns = campaign_checks(biased, 0.005, 0.0025, 0.0075)
    assert checks["bias"] == pytest.approx(0.00115, rel=0.02) and any("+23.0%" in w for w in warns)
    edge = SimpleNamespace(best=np.r_[np.full(5, 0.0075), rng.normal(0.005, 2e-4, 95)])
    checks, warns = campaign_checks(edge, 0.005, 0.0025, 0.0075)
    assert checks["at_bracket_edge"] == 5 and any("edge of the bracket" in w for w in warns)


@pytest.mark.parametrize(
    "argv,match",
    [
        (["--theta-e", "0.005", "--lens-pix", "40", "0.5"], "outside"),
        (["--theta-e", "-0.005"], "--theta-e: must be > 0"),
        (["--theta-e", "0.005", "--pixscale", "0"], "--pixscale: must be > 0"),
    ],
)
def test_simulate_errors(tmp_path, capsys, argv, match):
    assert main(["simulate", "--out", str(tmp_path / "x.fits")] + argv + ["--npix", "21"]) == 2
    assert match in capsys.readouterr().err


def test_scan_errors(tmp_path, capsys):
    out = tmp_path / "sim.fits"
    main(["simulate", "--theta-e", "0.005", "--out", str(out)] + TINY)
    base = ["scan", "--source", "shapelets", "--method", "fast", str(out), "--grid", "0.002", "0.01", "5", "--nmax", "5"]
    cases = [
        (["--lens-pix", "2.0", "-3.0"], "pixel centre"),
        (["--lens-pix", "30.5", "0.5"], "outside"),
        (["--lens-pix", "2.5", "-2.5", "--beta", "0"], "--beta: must be > 0"),
        (["--lens-pix", "2.5", "-2.5", "--nmax", "-1"], "--nmax: must be an integer >= 0"),
    ]
    for extra, match in cases:
        capsys.readouterr()
        assert main(base + extra) == 2, extra
        assert match in capsys.readouterr().err
    capsys.readouterr()
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(out), "--lens-pix", "2.5", "-2.5", "--grid", "0", "0.01", "5"]) == 2
    assert "--grid" in capsys.readouterr().err


def test_reproduce_table1_tiny(tmp_path, capsys):
    """Two of the four rows (one per theta_E, both lens offsets): the whole pipeline, Fig. 1-2
    included; each extra row is one more compiled campaign."""
    assert main(["reproduce", "table1", "--out", str(tmp_path), "--realizations", "2", "--quick", "--no-progress",
                 "--cases", "3", "2"]) == 0
    md = (tmp_path / "table1.md").read_text()
    assert md.count("\n| 0.0") == 2  # the two Table 1 rows asked for
    for f in ("fig1_lensed_image.png", "fig2_chi2.png", "table1.json"):
        assert (tmp_path / f).stat().st_size > 1000
    rows = json.loads((tmp_path / "table1.json").read_text())["cases"]
    assert [(r["case"], r["theta_e"], r["lens_pix"]) for r in rows] == [(2, 0.005, [2.5, -2.5]), (3, 0.01, [5.5, -2.5])]
    for r in rows:  # two realisations, each a fit inside its bracket around the truth
        assert 0.5 * r["theta_e"] < r["median"] < 1.5 * r["theta_e"]
    assert main(["reproduce", "table1", "--out", str(tmp_path), "--quick", "--cases", "5"]) == 2
    assert "--cases are Table 1 rows 1..4" in capsys.readouterr().err


def test_table1_paper_errors_match_the_paper_source(shared_dir):
    """The paper's Table 1 errors that nsmass compares with, read from the LaTeX source."""
    import re

    from nsmass.studies.paper import TABLE1

    tex = (shared_dir / "paper" / "tian_mao_2012.tex").read_text()
    row = tex[tex.index("$1\\sigma$ error &"):]
    row = row[: row.index("\\hline")]
    errs = []
    for cell in row.split("&")[1:]:
        pm = re.search(r"\\pm\s*([0-9.]+)", cell)
        if pm:
            errs.append((float(pm.group(1)), float(pm.group(1))))
        else:
            plus = float(re.search(r"\^\{\+([0-9.]+)", cell).group(1))
            minus = float(re.search(r"_\{-([0-9.]+)", cell).group(1))
            errs.append((minus, plus))
    assert errs == [tuple(c["paper_err"]) for c in TABLE1]


def test_beta_command(tmp_path, capsys):
    out = tmp_path / "sim.fits"
    main(["simulate", "--theta-e", "0.005", "--out", str(out)] + TINY)
    capsys.readouterr()
    res = run_json(capsys, ["beta", str(out), "--json"])
    assert res["refregier"] == pytest.approx(np.sqrt(0.004 * 21 * 0.004))  # sqrt(pixel x field)
    assert res["refregier_1sig"] == 0.02


def test_simulate_sersic_n1_is_exponential(tmp_path):
    """--profile sersic --sersic-n 1 without a core: the noise-free counts fall off as
    exp(-b_1 r/R_e), b_1 = 1.678 (scipy: gammaincinv(2, 0.5))."""
    from scipy.special import gammaincinv

    from nsmass.model.pixels import PixelGrid
    from nsmass.model.simulate import SimulationConfig, SourceProfile, mean_counts

    cfg = SimulationConfig(theta_e=1e-9, lens_pix=(0.5, 0.5), grid=PixelGrid(21, 21, 0.004),
                           source=SourceProfile("sersic", r_e=0.05, r_c=0.0, n=1.0))
    mu = np.asarray(mean_counts(cfg))
    ratio = mu[10, 15] / mu[10, 20]  # x = 0.02" and 0.04" on the centre row
    assert ratio == pytest.approx(np.exp(gammaincinv(2, 0.5) * 0.02 / 0.05), rel=1e-9)
    assert main(["simulate", "--theta-e", "0.005", "--profile", "sersic", "--sersic-n", "1.5", "--out",
                 str(tmp_path / "s.fits")] + TINY) == 0


def test_reproduce_telescope_quick(tmp_path, capsys):
    """The Table-1-with-a-telescope pipeline on the quick set-up (two configurations, three
    realisations): its files, and the one number three realisations can show -- images
    through the J-band PSF fitted without one come out far low (measured: -37 %)."""
    out = tmp_path / "tel"
    assert main(["reproduce", "telescope", "--quick", "--realizations", "3", "--cases", "2", "--configs", "none",
                 "J_ignored", "--out", str(out), "--no-progress"]) == 0
    rows = json.loads((out / "telescope.json").read_text())["rows"]
    by = {r["config"]: r for r in rows}
    assert set(by) == {"none", "J_ignored"} and by["none"]["n"] == 3 and by["J_ignored"]["psf"] is None
    assert by["J_ignored"]["bias"] < -0.2 * 0.005 and abs(by["none"]["bias"]) < 0.05 * 0.005
    assert (out / "telescope.md").exists() and (out / "telescope.png").stat().st_size > 1000
    assert main(["reproduce", "telescope", "--quick", "--configs", "L_band", "--out", str(out)]) == 2
    assert "unknown --configs L_band" in capsys.readouterr().err


def test_nsmass_warnings_print_as_the_commands_warning_lines(capsys):
    """Inside a command, nsmass's own UserWarnings are ``WARNING: ...`` lines on stderr (as
    the commands' other warnings); a warning from another package keeps Python's form."""
    import warnings

    from nsmass.cli import _nsmass_warnings_as_lines

    with pytest.warns(UserWarning, match="not ours") as seen:  # Python's machinery gets the other one
        with _nsmass_warnings_as_lines():
            warnings.simplefilter("always")
            warnings.warn_explicit("slow path ahead", UserWarning, "/site/nsmass/inference/collapsed.py", 10)
            warnings.warn_explicit("not ours", UserWarning, "/site/otherpkg/mod.py", 3)
    assert capsys.readouterr().err == "WARNING: slow path ahead\n"
    assert [str(w.message) for w in seen] == ["not ours"]
    assert warnings.showwarning.__name__ != "show"  # restored
