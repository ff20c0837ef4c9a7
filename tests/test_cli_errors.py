"""Bad input through the command line: exit code 2 and one message naming the problem,
raised before any computation; no traceback, no silent wrong answer, no lost result.

Most cases stop before anything is compiled, so this file is cheap; the few that fit
use a 21x21 image and n_max <= 5."""

import json
from pathlib import Path

import numpy as np
import pytest
from astropy.io import fits

from nsmass.cli import main

TINY = ["--npix", "21", "--photons", "2e6"]
FIT = ["--nmax", "4", "--beta", "0.02"]


@pytest.fixture(scope="module")
def image(tmp_path_factory):
    path = tmp_path_factory.mktemp("err") / "sim.fits"
    assert main(["simulate", "--theta-e", "0.006", "--seed", "1", "--out", str(path)] + TINY) == 0
    return path


def fails(capsys, argv, *needles, code=2):
    """Run ``argv``; assert the exit code and that every needle is in stderr."""
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == code, (argv, rc, err)
    assert "Traceback" not in err
    for n in needles:
        assert n in err, (n, err)
    return err


def _edit_fits(src, dst, fn):
    with fits.open(src) as h:
        h = fits.HDUList([x.copy() for x in h])
    fn(h)
    h.writeto(dst, overwrite=True)
    return dst


# ------------------------------------------------------------------ files that are not what they claim
def test_truncated_fits(image, tmp_path, capsys):
    t = tmp_path / "t.fits"
    t.write_bytes(image.read_bytes()[: image.stat().st_size // 2])
    fails(capsys, ["scan", "--source", "shapelets", "--method", "fast", t, "--lens-pix", 2.5, -2.5, "--grid", 0.002, 0.01, 5], "truncated")


@pytest.mark.parametrize("value, needle", [(True, "boolean"), (1e6, "not a plausible pixel size"),
                                           ("abc", "not a number")])
def test_bad_pixscale(image, tmp_path, capsys, value, needle):
    def edit(h):  # (in both headers, where nsmass writes it: one alone is a disagreement, refused as such)
        h["IMAGE"].header["PIXSCALE"] = value
        h[0].header["PIXSCALE"] = value
    bad = _edit_fits(image, tmp_path / "p.fits", edit)
    fails(capsys, ["scan", "--source", "shapelets", "--method", "fast", bad, "--lens-pix", 2.5, -2.5, "--grid", 0.002, 0.01, 5], "PIXSCALE", needle)


def test_all_zero_image(image, tmp_path, capsys):
    def edit(h):
        h["IMAGE"].data[:] = 0.0
    bad = _edit_fits(image, tmp_path / "z.fits", edit)
    fails(capsys, ["scan", "--source", "shapelets", "--method", "fast", bad, "--lens-pix", 2.5, -2.5, "--grid", 0.002, 0.01, 5], "exactly zero")


def test_zero_variance_names_the_cause(image, tmp_path, capsys):
    def edit(h):
        h["VARIANCE"].data[3, 4] = 0.0
    bad = _edit_fits(image, tmp_path / "v.fits", edit)
    fails(capsys, ["scan", "--source", "shapelets", "--method", "fast", bad, "--lens-pix", 2.5, -2.5, "--grid", 0.002, 0.01, 5], "row 3, column 4",
          "zero-count")


def test_summarize_a_netcdf_that_is_not_a_posterior(tmp_path, capsys):
    import xarray as xr

    path = tmp_path / "other.nc"
    xr.Dataset({"a": ("x", np.arange(3.0))}).to_netcdf(path, engine="h5netcdf")
    fails(capsys, ["summarize", path], "not an nsmass posterior")
    fails(capsys, ["summarize", tmp_path], "is a directory")


def test_summarize_a_posterior_with_a_corrupt_chunk(tmp_path, capsys):
    """A posterior file whose compressed data chunk is garbled, its headers intact (located by
    h5py): one line, exit 2 (issue 45: a clean summary line, then a traceback at the lazy read)."""
    import arviz as az
    import h5py

    path = tmp_path / "post.nc"
    draws = np.random.default_rng(0).normal(0.01, 1e-4, (2, 500))
    az.from_dict(posterior={"theta_e": draws}).to_netcdf(path, engine="h5netcdf")
    assert main(["summarize", str(path)]) == 0
    with h5py.File(path, "r") as h:
        info = h["posterior/theta_e"].id.get_chunk_info(0)
    raw = bytearray(path.read_bytes())
    mid = info.byte_offset + info.size // 4
    raw[mid:mid + info.size // 2] = np.random.default_rng(1).integers(0, 256, info.size // 2, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(raw))
    fails(capsys, ["summarize", path], "not a readable NetCDF/HDF5 posterior")


# ------------------------------------------------------------------ values refused at parse time
@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--theta-e", "0.005", "--seed", str(2**70), "--out", "x.fits"], "an integer in [0, 2^32 - 1] (a seed)"),
    (["simulate", "--theta-e", "nan", "--out", "x.fits"], "--theta-e: must be finite"),
    (["simulate", "--theta-e", "0.005", "--photons", "inf", "--out", "x.fits"], "--photons: must be finite"),
    (["simulate", "--theta-e", "0.005", "--npix", "21.5", "--out", "x.fits"], "--npix: must be an integer"),
    (["exptime", "--mag-j", "inf"], "--mag-j: must be finite"),
    (["exptime", "--mag-j", "nan"], "--mag-j: must be finite"),
    (["exptime", "--mag-j", "20", "--sky-mag", "nan"], "--sky-mag: must be finite"),
    (["forecast", "--mag-j", "nan", "--hours", "1"], "--mag-j: must be finite"),
    (["forecast", "--mag-j", "20", "--hours", "0"], "--hours: must be > 0"),
    (["swept-area", "--per-pulsar", "--mass", "-1"], "--mass: must be > 0"),
    (["mc", "--theta-e", "0.005", "--chunk", "0"], "--chunk: must be an integer >= 1"),
    (["mc", "--theta-e", "0.005", "--realizations", "0"], "--realizations: must be an integer >= 1"),
    (["sample", "x.fits", "--lens-pix", "2.5", "-2.5", "--distance-pc", "160", "--chains", "0", "--out", "p.nc"],
     "--chains: must be an integer >= 1"),
])
def test_parse_time_refusals(capsys, argv, needle):
    fails(capsys, argv, needle)


def test_grid_count_must_be_an_integer(image, capsys):
    fails(capsys, ["scan", "--source", "shapelets", "--method", "fast", image, "--lens-pix", 2.5, -2.5, "--grid", 0.002, 0.01, 2.7], "--grid N must be an integer")


def test_simulate_refuses_a_lens_on_a_pixel_centre(tmp_path, capsys):
    out = tmp_path / "c.fits"
    fails(capsys, ["simulate", "--theta-e", 0.005, "--lens-pix", 0, 0, "--out", out] + TINY, "pixel centre")
    assert not out.exists()


def test_simulate_refuses_zero_counts_with_the_raw_count_variance(tmp_path, capsys):
    out = tmp_path / "z.fits"
    fails(capsys, ["simulate", "--theta-e", 0.005, "--photons", 50, "--sky-ratio", 0, "--out", out] + TINY[:2],
          "zero counts", "--variance model")
    assert not out.exists()


# ------------------------------------------------------------------ memory budget, before anything is built
@pytest.mark.parametrize("argv", [
    ["simulate", "--theta-e", "0.005", "--npix", "2000001", "--out", "{tmp}/x.fits"],
    ["mc", "--theta-e", "0.005", "--nmax", "100000", "--realizations", "2", "--no-progress"],
    ["forecast", "--mag-j", "20", "--hours", "1", "--nmax", "100000", "--no-progress"],
    ["scan", "--source", "shapelets", "--method", "fast", "{image}", "--lens-pix", "2.5", "-2.5", "--grid", "0.002", "0.01", "5", "--nmax", "100000"],
    ["sample", "{image}", "--lens-pix", "2.5", "-2.5", "--distance-pc", "160", "--distance-err", "16pc",
     "--nmax", "100000", "--out", "{tmp}/p.nc"],
    ["sample", "{image}", "--lens-pix", "2.5", "-2.5", "--distance-pc", "160", "--distance-err", "16pc",
     "--nmax", "100000", "--model", "collapsed", "--out", "{tmp}/p.nc"],
])
def test_memory_budget_is_checked_in_every_command(image, tmp_path, capsys, argv):
    argv = [a.format(tmp=tmp_path, image=image) for a in argv]
    fails(capsys, argv, "memory budget")


# ------------------------------------------------------------------ output paths checked before computing
def test_output_paths_are_checked_first(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    d = tmp_path / "adir"
    d.mkdir()
    fails(capsys, ["simulate", "--theta-e", 0.005, "--out", d] + TINY, "is a directory")
    fails(capsys, ["simulate", "--theta-e", 0.005, "--out", tmp_path / "afile" / "x.fits"] + TINY,
          "is a file, not a folder")
    # the image does not exist: a --plot error proves the path was checked before reading anything
    fails(capsys, ["scan", "--source", "shapelets", "--method", "fast", tmp_path / "missing.fits", "--lens-pix", 2.5, -2.5, "--grid", 0.002, 0.01, 5,
                   "--plot", d], "--plot", "is a directory")
    fails(capsys, ["mc", "--theta-e", 0.005, "--checkpoint", tmp_path / "afile" / "c.npz"] + TINY, "--checkpoint")
    fails(capsys, ["sample", tmp_path / "missing.fits", "--lens-pix", 2.5, -2.5, "--distance-pc", 160,
                   "--distance-err", "16pc", "--out", d], "is a directory")
    fails(capsys, ["reproduce", "table1", "--out", tmp_path / "afile"], "is a file, not a folder")
    fails(capsys, ["demo", "--out", tmp_path / "afile" / "sub"], "is a file, not a folder")


# ------------------------------------------------------------------ checkpoints
def _bad_checkpoints(tmp_path):
    trunc = tmp_path / "trunc.npz"
    np.savez(trunc, index=np.arange(3), best=np.ones(3), neg2lnl=np.ones(3), curvature=np.ones(3),
             digest=np.array("x"))
    trunc.write_bytes(trunc.read_bytes()[:100])
    text = tmp_path / "text.npz"
    text.write_text("hello")
    nodigest = tmp_path / "nodigest.npz"
    np.savez(nodigest, index=np.arange(3), best=np.ones(3))
    folder = tmp_path / "folder.npz"
    folder.mkdir()
    return [(trunc, "cannot be read"), (text, "cannot be read"), (nodigest, "not an nsmass campaign checkpoint"),
            (folder, "is a directory")]


def test_bad_checkpoints_are_refused(tmp_path, capsys):
    for path, needle in _bad_checkpoints(tmp_path):
        fails(capsys, ["mc", "--theta-e", 0.006, "--realizations", 2, "--checkpoint", path, "--no-progress"] + TINY
              + FIT, needle)


def test_ctrl_c_during_mc_says_how_to_resume(tmp_path, capsys, monkeypatch):
    from nsmass.inference import montecarlo

    ckpt = tmp_path / "mc.npz"
    save = montecarlo._save_checkpoint
    calls = []

    def save_then_interrupt(*args):
        save(*args)
        calls.append(1)
        if len(calls) == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(montecarlo, "_save_checkpoint", save_then_interrupt)
    argv = ["mc", "--theta-e", 0.006, "--lens-pix", 2.5, -2.5, "--realizations", 3, "--chunk", 1, "--seed", 4,
            "--checkpoint", ckpt, "--no-progress", "--json"] + TINY + FIT
    err = fails(capsys, argv, "interrupted after 1 of 3", str(ckpt), "again to resume", code=130)
    assert "KeyboardInterrupt" not in err
    assert main([str(a) for a in argv]) == 0  # resumes: two more realisations
    res = json.loads(capsys.readouterr().out)
    assert res["n"] == 3 and len(calls) == 3


def test_checkpoint_of_another_nsmass_version_is_refused(tmp_path, capsys, monkeypatch):
    from nsmass.inference import montecarlo

    ckpt = tmp_path / "mc.npz"
    argv = ["mc", "--theta-e", 0.006, "--realizations", 1, "--checkpoint", ckpt, "--no-progress"] + TINY + FIT
    assert main([str(a) for a in argv]) == 0
    monkeypatch.setattr(montecarlo, "__version__", "99.0")
    fails(capsys, argv + ["--realizations", 2], "different campaign configuration or nsmass version")


# ------------------------------------------------------------------ answers that must carry a warning
def test_scan_reports_a_grid_edge_and_writes_strict_json(image, capsys):
    capsys.readouterr()
    assert main([str(a) for a in ["scan", "--source", "shapelets", "--method", "fast", image, "--lens-pix", 2.5, -2.5, "--grid", 0.0005, 0.002, 4, "--json",
                                  "--no-progress"] + FIT]) == 0
    cap = capsys.readouterr()

    def no_nan(text):
        raise AssertionError(f"bare {text} in JSON")

    out = json.loads(cap.out, parse_constant=no_nan)
    assert out["best"]["at_grid_edge"] is True
    assert out["best"]["theta_e"] == pytest.approx(0.002, rel=1e-3)  # true 0.006: the upper end
    assert any("edge" in w for w in out["warnings"]) and "WARNING" in cap.err


def test_beta_says_when_the_evidence_maximum_is_the_search_bound(image, capsys):
    capsys.readouterr()
    # the evidence of this image peaks near beta ~ 0.01-0.02": a range below it ends at its top
    assert main([str(a) for a in ["beta", image, "--theta-e", 0.006, "--nmax", 3, "--beta-range", 0.002, 0.003,
                                  "--json", "--no-progress"]]) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert out["at_bound"] is True and out["evidence"] == pytest.approx(0.003, rel=0.01)
    assert "search bound" in cap.err


def test_pairs_refuses_bad_tables_and_quantities(tmp_path, capsys):
    from astropy.table import MaskedColumn, Table

    empty = tmp_path / "empty.ecsv"
    Table({"ra": np.array([], float), "dec": np.array([], float)}).write(empty)
    strings = tmp_path / "strings.ecsv"
    Table({"ra": ["19:03:37", "10:00:00"], "dec": [1.0, 2.0]}).write(strings)
    blank = tmp_path / "blank.ecsv"
    Table({"ra": MaskedColumn([10.0, 20.0], mask=[False, True]), "dec": [1.0, 2.0]}).write(blank)
    fails(capsys, ["pairs", "--galaxies", empty], "has no rows")
    fails(capsys, ["pairs", "--galaxies", strings], "is not numeric")
    fails(capsys, ["pairs", "--galaxies", blank], "row 1")  # an empty cell is not RA = 0
    fails(capsys, ["pairs", "--galaxies", blank, "--radius", "foo"], "--radius", "not a quantity")
    fails(capsys, ["pairs", "--galaxies", blank, "--radius", "3yr"], "--radius needs a positive angle")
    fails(capsys, ["pairs", "--galaxies", blank, "--epoch", "yesterday"], "--epoch", "neither an MJD")


def test_help_states_every_default():
    """Every option with a default shows it in --help (the formatter adds it where the
    text does not)."""
    import argparse

    from nsmass.cli import build_parser
    from nsmass.cli.options import HelpFormatter

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    checked = 0
    for name, parser in sub.choices.items():
        fmt = HelpFormatter(name)
        for action in parser._actions:
            if not action.option_strings or action.default in (None, False, argparse.SUPPRESS):
                continue
            text = fmt._get_help_string(action) % {"default": action.default}
            assert "default" in text.lower() or "paper" in text.lower(), (name, action.option_strings, text)
            checked += 1
    assert checked > 60


def test_readme_exptime_example_reproduces_table4(capsys):
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    line = next(x for x in readme.splitlines() if x.startswith("nsmass exptime"))
    argv = line.split("#")[0].split()[1:]
    assert "--box" in argv and argv[argv.index("--box") + 1] == "0.28"  # Table 4's caption
    assert main(argv + ["--json"]) == 0
    hours = json.loads(capsys.readouterr().out)["hours"]
    assert hours == pytest.approx(20.8, rel=0.04)  # paper Table 4: J = 19.496 -> 20.8 h


def test_no_command_writes_over_its_own_inputs(tmp_path, capsys):
    """``pairs --out`` onto its --galaxies table or --psrcat database and ``forecast --out`` onto its
    --pairs table or --psrcat database are refused before anything is read (issue 45); the files
    survive byte for byte."""
    gal, db, pairs = tmp_path / "gal.ecsv", tmp_path / "psr.db", tmp_path / "pairs.ecsv"
    for p in (gal, db, pairs):
        p.write_text("keep me")
    fails(capsys, ["pairs", "--galaxies", gal, "--psrcat", db, "--out", gal], "is the command's input --galaxies")
    fails(capsys, ["pairs", "--galaxies", gal, "--psrcat", db, "--out", db], "is the command's input --psrcat")
    fails(capsys, ["forecast", "--hours", 2, "--pairs", pairs, "--psrcat", db, "--out", pairs], "is the command's input --pairs")
    fails(capsys, ["forecast", "--hours", 2, "--pairs", pairs, "--psrcat", db, "--out", db], "is the command's input --psrcat")
    assert all(p.read_text() == "keep me" for p in (gal, db, pairs))
    fails(capsys, ["forecast", "--hours", 2, "--pairs", pairs, "--psrcat", tmp_path / "none.db"],
          "no such psrcat database")


def test_contradictory_or_infinite_settings_are_refused(tmp_path, capsys, monkeypatch):
    fails(capsys, ["compare", "--only-mass", "--no-mass", "--out", tmp_path / "c"], "exclude each other")
    assert not (tmp_path / "c").exists()
    monkeypatch.setenv("NSMASS_MEMORY_BUDGET", "inf")
    fails(capsys, ["simulate", "--theta-e", 0.005, "--out", tmp_path / "s.fits"] + TINY,
          "NSMASS_MEMORY_BUDGET must be a finite number of bytes")


def test_sigterm_mid_write_leaves_no_temporary_file(tmp_path, capsys, monkeypatch):
    """SIGTERM while a file is being written (here: just before the temporary file would replace
    the output) exits 143 and removes the temporary file, as Ctrl-C does (issue 45: it was left
    as a hidden ``.NAME.*.tmp``)."""
    import os
    import signal

    import nsmass.observation.io as io_mod

    def replace_then_term(src, dst):
        os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(io_mod.os, "replace", replace_then_term)
    fails(capsys, ["simulate", "--theta-e", 0.005, "--out", tmp_path / "s.fits"] + TINY, "terminated (SIGTERM)",
          code=143)
    assert list(tmp_path.iterdir()) == []
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # (restored after the command)


def test_a_scheduler_address_that_is_not_one_is_refused_before_anything_is_made(tmp_path, capsys):
    """``--scheduler garbage`` (issue 45: a ValueError traceback; grid left a half-made --out)."""
    fails(capsys, ["mc", "--theta-e", 0.005, "--scheduler", "garbage"] + TINY, "is not a Dask scheduler address")
    spec = tmp_path / "g.toml"
    spec.write_text("")
    fails(capsys, ["grid", spec, "--out", tmp_path / "g", "--scheduler", "garbage"], "is not a Dask scheduler address")
    assert not (tmp_path / "g").exists()
