"""``scan --source auto`` (the default) through the command line: what it reports and what
it refuses.  The numbers behind the choice are tested in tests/inference/test_source.py."""

import json

import numpy as np
import pytest
from conftest import simulated_image

from nsmass.cli import main
from nsmass.inference.source import NMAX_LADDER
from nsmass.inference.systematics import load_systematic


@pytest.fixture(scope="module")
def image(tmp_path_factory):
    return simulated_image(tmp_path_factory.mktemp("src") / "sim.fits", 2)


SCAN = ["--lens-pix", "2.5", "-2.5", "--grid", "0.002", "0.01", "10", "--no-progress"]


def test_auto_reports_its_choice_and_the_misfit(image, capsys):
    capsys.readouterr()
    assert main(["scan", str(image), *SCAN[:-1], "--json"]) == 0  # (with its progress bars)
    cap = capsys.readouterr()
    # every stage shows progress, the evidence's pilot too (a few seconds before its ladder)
    for bar in ("source model (pilot theta_E)", "source model (evidence)", "scan:", "best fit:"):
        assert bar in cap.err
    res = json.loads(cap.out)
    src = res["source"]
    assert src["source"] == "shapelets-prior" and src["basis"] == "triangular"
    assert src["nmax"] in NMAX_LADDER and res["nmax"] == src["nmax"] and res["beta"] == src["beta"]
    # the ladder stops before a third of the 441 pixels would be coefficients
    assert all(3 * c["coefficients"] <= 21 * 21 for c in src["candidates"][1:])
    assert min(c["neg2lnz"] for c in src["candidates"]) == pytest.approx(
        next(c["neg2lnz"] for c in src["candidates"] if c["nmax"] == src["nmax"]))
    assert src["prior"]["amplitude"] > 0 and 0 <= src["prior"]["decay"] <= 3
    assert "nsmass scan: source: shapelets with an order-law prior" in cap.err
    # the effective dof: fewer amplitudes determined than coefficients
    k = (src["nmax"] + 1) * (src["nmax"] + 2) // 2
    assert 21 * 21 - k - 1 < res["best"]["dof"] < 21 * 21 - 1
    assert set(res["misfit"]) >= {"rule", "npix", "chi2", "dof", "sigma", "significant"}
    # nsmass's own smooth galaxy is held: no misfit warning
    assert not res["misfit"]["significant"] and abs(res["best"]["chi2_sigma"]) < 3
    assert 0.004 < res["best"]["theta_e"] < 0.008
    # the shipped systematic on each side, hypot(s sigma, f theta_E) about the calibrated centre
    # (nsmass.inference.systematics)
    sy, b = res["source_systematic"], res["best"]
    if sy is None:
        assert load_systematic("auto") is None and "err_minus_total" not in b
    else:
        assert sy["scale"] == load_systematic("auto").scale
        # the image's total-flux S/N, by hand from the file; this faint image is not warned for it
        from nsmass.observation.io import read_fits

        d = read_fits(image)
        assert sy["snr"] == pytest.approx(np.sum(d.image) / np.sqrt(np.sum(d.variance)), rel=1e-12)
        assert sy["snr_problem"] is None and not any("S/N" in w for w in res["warnings"])
        # about the centre theta_E + shift sigma_stat, sigma_stat the mean of the two errors
        c = b["theta_e"] + sy["shift"] * 0.5 * (b["err_minus"] + b["err_plus"])
        assert b["theta_e_calibrated"] == pytest.approx(c, rel=1e-12)
        fl, fl95 = sy["floor"] * c, sy["floor95"] * c
        assert b["err_minus_total"] == pytest.approx(np.hypot(sy["scale"] * b["err_minus"], fl), rel=1e-12)
        assert b["err_plus_total"] == pytest.approx(np.hypot(sy["scale"] * b["err_plus"], fl), rel=1e-12)
        assert b["interval68"][0] == pytest.approx(c - b["err_minus_total"], rel=1e-12)
        assert b["interval95"][1] == pytest.approx(c + 1.96 * np.hypot(sy["scale95"] * b["err_plus"], fl95), rel=1e-12)


def test_auto_with_lens_light_reports_the_fluxs_calibrated_interval(tmp_path, capsys):
    """``--lens-light point`` on an image with 2e4 photons from the lens: ``best`` holds the lens
    flux's interval with the shipped factors, centred on flux + shift err, half-widths scale err
    and 1.96 scale95 err (nsmass.inference.systematics.FluxSystematic), and the text says so."""
    path = tmp_path / "lens.fits"
    assert main(["simulate", "--theta-e", "0.006", "--seed", "4", "--npix", "21", "--photons", "2e6",
                 "--lens-flux", "2e4", "--out", str(path)]) == 0
    capsys.readouterr()
    assert main(["scan", str(path), *SCAN, "--lens-light", "point", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    b, sy = res["best"], load_systematic("auto")
    if sy is None or sy.lens_flux is None:
        assert "lens_flux_err_total" not in b
        return
    lf = res["source_systematic"]["lens_flux"]
    assert lf["scale"] == sy.lens_flux.scale and lf["shift"] == sy.lens_flux.shift
    c = b["lens_flux"] + lf["shift"] * b["lens_flux_err"]
    assert b["lens_flux_calibrated"] == pytest.approx(c, rel=1e-12)
    assert b["lens_flux_err_total"] == pytest.approx(lf["scale"] * b["lens_flux_err"], rel=1e-12)
    assert b["lens_flux_interval68"] == pytest.approx([c - b["lens_flux_err_total"], c + b["lens_flux_err_total"]])
    w95 = 1.96 * lf["scale95"] * b["lens_flux_err"]
    assert b["lens_flux_interval95"] == pytest.approx([c - w95, c + w95])
    assert abs(b["lens_flux"] - 2e4) < 5 * b["lens_flux_err"]  # (a smooth galaxy the basis holds)
    assert main(["scan", str(path), *SCAN, "--lens-light", "point"]) == 0
    assert "lens light with the source model's systematic" in capsys.readouterr().out


@pytest.mark.parametrize("argv, needle", [
    (["--source", "shapelets", "--beta-range", "0.01", "0.03"], "--beta-range bound the evidence's search"),
    (["--source", "shapelets", "--decay-range", "0", "2"], "--decay-range bound the evidence's search"),
    (["--source", "pixels", "--nmax", "12"], "--source pixels has no shapelets: drop --nmax"),
    (["--source", "pixels", "--beta", "0.02"], "--source pixels has no shapelets: drop --beta"),
    (["--source", "pixels", "--regularisation-range", "10", "1"], "regularisation range"),
    (["--source", "pixels", "--method", "direct"], "--method chooses the shapelets' likelihood path"),
    (["--source", "pixels", "--bias-check"], "--bias-check refits the shapelets"),
    (["--mesh-stride", "3"], "--mesh-stride set the pixelated source: give --source pixels"),
    (["--source", "shapelets", "--regularisation", "gradient"], "--regularisation set the pixelated source"),
    (["--decay-range", "2", "1"], "decay range"),
    (["--beta-range", "0.03", "0.01"], "beta range"),
    (["--coef-sigma", "5"], "--source shapelets with --coef-sigma"),
])
def test_bad_source_options_are_refused(image, capsys, argv, needle):
    capsys.readouterr()
    assert main(["scan", str(image), *SCAN, *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_reproduce_realgal_quick_writes_its_tables_and_resumes(tmp_path, capsys):
    """One --quick image (21x21, lenstronomy-rendered AEGIS galaxy) fitted with the paper's
    shapelets and with the patch (which runs auto's evidence search first): the tables and
    figure are written, each model's row holds its fit, and a second run resumes without fitting."""
    from pathlib import Path

    gal = Path(__file__).parent / "data" / "galaxies"
    argv = ["reproduce", "realgal", "--quick", "--realizations", "1", "--galaxies", str(gal), "--out",
            str(tmp_path), "--no-progress", "--models", "shapelets", "patch"]
    assert main(argv) == 0
    out = json.loads((tmp_path / "realgal.json").read_text())
    assert [s["model"] for s in out["summary"]] == ["shapelets", "patch"]
    row = out["rows"][0]
    assert set(row["fits"]) == {"shapelets", "patch"} and row["truth"]["npix"] == 21
    assert 0.004 <= row["truth"]["theta_e"] <= 0.012
    for f in row["fits"].values():
        assert np.isfinite(f["theta_e"]) and f["sigma"] > 0
    p = row["fits"]["patch"]
    assert p["chosen"]["patch_sigma"] > 0 and p["chosen"]["nmax"] > 0 and "evidence_gain" in p["chosen"]
    assert p["theta_e"] - 1.96 * p["err_minus"] < p["theta_e"] < p["interval95"][1]
    assert (tmp_path / "realgal.png").stat().st_size > 0 and "| patch | 1 |" in (tmp_path / "realgal.md").read_text()
    before = (tmp_path / "realgal.jsonl").read_text()
    capsys.readouterr()
    assert main(argv) == 0
    assert (tmp_path / "realgal.jsonl").read_text() == before


def test_scan_resamples_a_finely_sampled_psf_and_says_so(tmp_path, capsys):
    """A PSF written at 0.8 mas for 4-mas pixels is fitted at 4/3 mas on 3 x 3 sub-pixels
    (stderr and the JSON's psf_sampling say so); that the fit then agrees with one at the
    given sampling is tests/model/test_psf_sampling.py's."""
    path = tmp_path / "fine.fits"
    assert main(["simulate", "--theta-e", "0.008", "--seed", "3", "--npix", "21", "--photons", "2e6",
                 "--psf-preset", "airy", "--psf-oversample", "5", "--out", str(path)]) == 0
    base = ["scan", str(path), *SCAN, "--source", "shapelets", "--nmax", "4", "--beta", "0.02", "--method", "direct",
            "--json"]
    capsys.readouterr()
    assert main(base) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    info = res["psf_sampling"][0]
    assert info["given_k"] == 5 and info["k"] == 3 and info["tried"][-1]["epsf_max_diff"] < 0.01
    assert "PSF resampled from 0.8 to 1.33 mas cells" in cap.err
    assert abs(res["best"]["theta_e"] - 0.008) < 4 * res["best"]["sigma_laplace"]


@pytest.mark.parametrize("source", ["auto", "shapelets"])
def test_no_path_within_the_memory_budget_is_refused_naming_the_knobs(image, capsys, monkeypatch, source):
    monkeypatch.setenv("NSMASS_MEMORY_BUDGET", "100000")
    capsys.readouterr()
    assert main(["scan", str(image), *SCAN, "--source", source]) == 2
    err = capsys.readouterr().err
    assert "over the memory budget" in err and "NSMASS_MEMORY_BUDGET" in err and "--nmax" in err


def test_realgal_knots_sources_are_galsim_randomknots():
    """``--sources knots``: GalSim's RandomKnots galaxies. The stamp holds the light GalSim
    puts inside its 5.76-half-light-radius box (an exponential disc keeps 97.6 % there, the
    knots drawn from it the same in expectation), and the study's default draws are unchanged."""
    pytest.importorskip("galsim")
    import galsim

    from nsmass.studies.realgal import draw_image, knots_stamp

    a, name = knots_stamp(3)
    assert name == "GalSim RandomKnots 3" and a.min() >= 0
    disc = galsim.Exponential(half_light_radius=1.0).drawImage(nx=96, ny=96, scale=0.06, method="no_pixel").array
    assert a.sum() == pytest.approx(disc.sum(), abs=0.03)  # the knots' 40 % scatter about the disc's share
    gal = __import__("pathlib").Path(__file__).parent / "data" / "galaxies"
    _, t = draw_image(1, 0, gal, quick=True, sources=("knots",))
    assert t["galaxy"].startswith("GalSim RandomKnots") and 0.004 <= t["theta_e"] <= 0.012
    # the AEGIS-only draws of earlier runs are kept: image 0 of seed 0 (docs/reproduction/realgal.json)
    _, t0 = draw_image(0, 0, gal)
    assert t0["galaxy"] == "AEGIS 17038 F606W" and t0["theta_e"] == pytest.approx(0.01050616191360218, rel=1e-15)


def test_patch_reports_its_posterior_and_keeps_the_shapelets_fit(image, capsys):
    """``--source patch`` (wiring; the numbers are tested in tests/inference/test_local_source.py):
    ``best`` carries the patch posterior's theta_E and intervals, ``patch`` the hyperparameters
    and the evidence gain, ``patch.shapelets_best`` the shapelets' fit; no calibrated floor.
    With n_max held at 6 the shapelets cannot hold nsmass's galaxy (reduced chi^2 3.6, theta_E
    6.80 mas for 6.00, both warned); the evidence wants the patch (gain 643 in -2 ln Z), whose
    fit is closer (6.44 mas, reduced chi^2 1.76)."""
    capsys.readouterr()
    assert main(["scan", str(image), *SCAN, "--source", "patch", "--nmax", "6", "--beta", "0.015", "--json"]) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    p, b = res["patch"], res["best"]
    assert "plus a local patch" in cap.err and p["source"] == "shapelets+patch"
    assert b["theta_e"] == p["theta_e"] and b["interval95"] == p["interval95"] and b["source"] == "shapelets+patch"
    assert b["interval95"][0] < b["interval68"][0] < b["theta_e"] < b["interval68"][1] < b["interval95"][1]
    assert res["source_systematic"] is None and "err_minus_total" not in b
    assert p["patch"]["nodes_per_axis"] == 19 and p["evidence_gain"] > 10
    sh = p["shapelets_best"]
    assert abs(b["theta_e"] - 0.006) < abs(sh["theta_e"] - 0.006) and p["reduced_chi2"] < b["reduced_chi2"]


def test_patch_refuses_several_frames(image, tmp_path, capsys):
    other = tmp_path / "other.fits"
    assert main(["simulate", "--theta-e", "0.006", "--seed", "3", "--npix", "21", "--out", str(other)]) == 0
    assert main(["scan", str(image), str(other), *SCAN, "--source", "patch"]) == 2
    assert "--source patch fits one frame" in capsys.readouterr().err


def test_reproduce_realgal_refuses_an_unknown_model(tmp_path, capsys):
    assert main(["reproduce", "realgal", "--quick", "--realizations", "1", "--out", str(tmp_path),
                 "--models", "pixels"]) == 2
    assert "unknown --models pixels: choose from auto, shapelets, patch" in capsys.readouterr().err


def test_realgal_photons_scale_the_same_draw_and_belong_to_realgal(tmp_path, capsys):
    """``reproduce realgal --photons N``: the same drawn image (galaxy, PSF, theta_E, lens)
    with its expected galaxy counts scaled to N (the variance's galaxy part is mu exactly);
    --photons for another study is refused."""
    from pathlib import Path

    from nsmass.studies.realgal import PHOTONS, SKY, draw_image

    gal = Path(__file__).parent / "data" / "galaxies"
    a, ta = draw_image(3, 7, gal, quick=True)
    b, tb = draw_image(3, 7, gal, quick=True, photons=PHOTONS / 4)
    assert ta == tb
    mu_a, mu_b = np.asarray(a.variance) - SKY, np.asarray(b.variance) - SKY
    lens = ta["lens_flux"]  # (its point image holds all its photons, as the galaxy its own)
    np.testing.assert_allclose(mu_b.sum(), PHOTONS / 4 + lens, rtol=1e-9)
    np.testing.assert_allclose(mu_a.sum(), PHOTONS + lens, rtol=1e-9)
    assert main(["reproduce", "table1", "--photons", "1e5", "--out", str(tmp_path / "t")]) == 2
    assert "--photons is realgal's" in capsys.readouterr().err


def test_pixels_scan_is_fit_pixels_on_the_file(image, capsys):
    """``--source pixels`` (wiring; the numbers are tested in tests/inference/test_pixel_source.py):
    ``best`` is :func:`~nsmass.inference.pixel_source.fit_pixels` on the same file with the
    scan's grid as its coarse points (theta_E to 1e-12), the grid's -2 ln Z and chi^2 are the
    scan's curves, and ``pixels`` holds the mesh, prior and candidates; no calibrated
    systematic, said."""
    from nsmass.inference.pixel_source import fit_pixels
    from nsmass.observation.io import read_fits

    capsys.readouterr()
    assert main(["scan", str(image), *SCAN, "--source", "pixels", "--json"]) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    b, p = res["best"], res["pixels"]
    assert "a pixelated source plane" in cap.err and b["source"] == "pixels" and res["method"] == "pixels"
    grid = np.linspace(0.002, 0.01, 10)
    f = fit_pixels(read_fits(image), (2.5, -2.5), (0.002, 0.01), grid=grid)
    assert b["theta_e"] == pytest.approx(f.theta_e, rel=1e-12) and b["interval95"] == pytest.approx(list(f.interval95))
    assert res["neg2lnl"] == pytest.approx(list(f.scan_neg2lnz)) and len(res["chi2"]) == 10
    assert min(res["neg2lnl"]) >= b["neg2lnl"] - 1e-9  # (the mode is at or below every grid point)
    assert p["mesh"]["vertices"] == f.mesh.size and set(p["candidates"]) == {"gradient", "curvature"}
    assert p["regularisation"] == min(p["candidates"], key=p["candidates"].get)
    assert res["source_systematic"] is None and any("not calibrated" in w for w in res["warnings"])
    assert set(res["misfit"]) >= {"rule", "npix", "chi2", "dof", "sigma", "significant"}


def test_pixels_refuses_several_frames_and_a_mesh_over_the_budget(image, tmp_path, capsys, monkeypatch):
    other = tmp_path / "other.fits"
    assert main(["simulate", "--theta-e", "0.006", "--seed", "3", "--npix", "21", "--out", str(other)]) == 0
    assert main(["scan", str(image), str(other), *SCAN, "--source", "pixels"]) == 2
    assert "--source pixels fits one frame" in capsys.readouterr().err
    monkeypatch.setenv("NSMASS_MEMORY_BUDGET", "1000000")
    assert main(["scan", str(image), *SCAN, "--source", "pixels"]) == 2
    err = capsys.readouterr().err
    assert "mesh vertices" in err and "raise --mesh-stride" in err and "Traceback" not in err
