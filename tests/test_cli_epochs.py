"""Several epochs of one galaxy from the command line: `scan A.fits B.fits` with a moving lens
(issue 10, points 2-3), its JSON `frames`, and the bad inputs it refuses."""

import json
import math

import astropy.units as u
import numpy as np
import pytest
from astropy.io import fits

from nsmass.cli import main
from nsmass.observation.sky import offset_to_radec

TINY = ["--npix", "21", "--photons", "2e6", "--theta-e", "0.006"]
FIT = ["--grid", "0.002", "0.012", "6", "--nmax", "5", "--beta", "0.015", "--json", "--no-progress"]
RADEC = ["150.1", "2.2"]
PM = (-30.0, 20.0)  # mas/yr: (mu_alpha cos delta, mu_delta)
T1, T2 = "2026-01-10T00:00:00", "2026-09-10T00:00:00"


def _sim(path, lens, date, seed, extra=()):
    argv = ["simulate", "--lens-pix", f"{lens[0]!r}", f"{lens[1]!r}", "--seed", str(seed), "--out", str(path),
            "--radec", *RADEC, "--date-obs", date] + TINY + list(extra)
    assert main(argv) == 0, argv


@pytest.fixture(scope="module")
def epochs(tmp_path_factory):
    """Epoch 1: the lens at (2.5, -2.5) px; epoch 2, 243 days later: where the proper motion
    takes it, by hand (north up, east left, 4-mas pixels: x = -alpha cos delta, y = delta)."""
    d = tmp_path_factory.mktemp("epochs")
    a, b = d / "a.fits", d / "b.fits"
    _sim(a, (2.5, -2.5), T1, 1)
    with fits.open(a) as h:
        from astropy.wcs import WCS

        c = offset_to_radec(WCS(h["IMAGE"].header), (21, 21), 2.5, -2.5)
    dt = (243.0) / 365.25
    lens2 = (2.5 - PM[0] * dt / 4.0, -2.5 + PM[1] * dt / 4.0)
    _sim(b, lens2, T2, 2)
    return a, b, (repr(float(c.ra.deg)), repr(float(c.dec.deg))), lens2


def _scan(capsys, argv):
    assert main(argv) == 0, capsys.readouterr().err
    cap = capsys.readouterr()
    return json.loads(cap.out), cap.err


def test_two_epochs_with_a_moving_lens(epochs, capsys):
    a, b, (ra, dec), lens2 = epochs
    moving = ["--lens-radec", ra, dec, "--pm-mas-yr", *(repr(v) for v in PM), "--pos-epoch", T1]
    joint, err = _scan(capsys, ["scan", "--source", "shapelets", "--method", "fast", str(a), str(b)] + moving + FIT)
    # the proper motion puts the lens where it was simulated, to 0.01 px (linear motion over 8 months)
    assert [f["image"] for f in joint["frames"]] == [str(a), str(b)]
    np.testing.assert_allclose(joint["frames"][0]["lens_pix"], [2.5, -2.5], atol=1e-3)
    np.testing.assert_allclose(joint["frames"][1]["lens_pix"], lens2, atol=1e-2)
    assert joint["frames"][1]["epoch_utc"].startswith("2026-09-10")
    assert joint["lens"]["pmra_mas_yr"] == PM[0] and "frame 2" not in err and str(b) in err
    # the joint fit at those pixels is the library's; it is tighter than either epoch alone
    by_pix, _ = _scan(capsys, ["scan", "--source", "shapelets", "--method", "fast", str(a), str(b), "--lens-pix", "2.5", "-2.5",
                               "--lens-pix", repr(lens2[0]), repr(lens2[1])] + FIT)
    assert joint["best"]["theta_e"] == pytest.approx(by_pix["best"]["theta_e"], rel=1e-4)
    singles = [_scan(capsys, ["scan", "--source", "shapelets", "--method", "fast", str(p), "--lens-pix", repr(z[0]), repr(z[1])] + FIT)[0]
               for p, z in ((a, (2.5, -2.5)), (b, lens2))]
    assert joint["best"]["sigma_laplace"] < min(s["best"]["sigma_laplace"] for s in singles)
    info = sum(1 / s["best"]["sigma_laplace"] ** 2 for s in singles)
    assert 1 / joint["best"]["sigma_laplace"] ** 2 >= 0.95 * info
    assert joint["best"]["dof"] == 2 * 441 - (36 + 1)
    assert abs(joint["best"]["theta_e"] - 0.006) < 4 * joint["best"]["sigma_laplace"] + 0.0007


def test_an_epoch_with_the_lens_off_the_frame(epochs, tmp_path, capsys):
    a, _, (ra, dec), _ = epochs
    off = tmp_path / "off.fits"
    assert main(["simulate", "--lens-pix", "40.5", "0.5", "--out", str(off), "--radec", *RADEC, "--date-obs", T2]
                + TINY) == 2  # a typo guard ...
    assert "outside" in capsys.readouterr().err
    _sim(off, (40.5, 0.5), T2, 3, ["--lens-off-frame"])  # ... unless it is meant
    capsys.readouterr()
    res, err = _scan(capsys, ["scan", "--source", "shapelets", "--method", "fast", str(a), str(off), "--lens-pix", "2.5", "-2.5", "--lens-pix", "40.5", "0.5"] + FIT)
    assert [f["lens_on_frame"] for f in res["frames"]] == [True, False]
    assert "off the frame" in err
    single, _ = _scan(capsys, ["scan", "--source", "shapelets", "--method", "fast", str(a), "--lens-pix", "2.5", "-2.5"] + FIT)
    assert res["best"]["sigma_laplace"] < single["best"]["sigma_laplace"]


def test_bad_epoch_input_is_refused(epochs, tmp_path, capsys):
    a, b, (ra, dec), _ = epochs
    moving = ["--lens-radec", ra, dec, "--pm-mas-yr", "-30", "20", "--pos-epoch", T1]
    # a moving lens needs every frame's date
    undated = tmp_path / "undated.fits"
    assert main(["simulate", "--lens-pix", "2.5", "-2.5", "--out", str(undated), "--radec", *RADEC] + TINY) == 0
    capsys.readouterr()
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(a), str(undated)] + moving + FIT) == 2
    assert "no observation date" in capsys.readouterr().err
    # frames without a WCS at different pixel scales cannot be registered
    p1, p2 = tmp_path / "p1.fits", tmp_path / "p2.fits"
    assert main(["simulate", "--out", str(p1)] + TINY) == 0
    assert main(["simulate", "--out", str(p2), "--pixscale", "0.005"] + TINY) == 0
    capsys.readouterr()
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(p1), str(p2), "--lens-pix", "2.5", "-2.5"] + FIT) == 2
    assert "different pixel scales" in capsys.readouterr().err
    # a WCS in one frame and not the other
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(a), str(p1), "--lens-pix", "2.5", "-2.5"] + FIT) == 2
    assert "no celestial WCS" in capsys.readouterr().err
    # rotated frames
    rot = tmp_path / "rot.fits"
    assert main(["simulate", "--out", str(rot), "--radec", *RADEC, "--pa-deg", "5"] + TINY) == 0
    capsys.readouterr()
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(a), str(rot), "--lens-pix", "2.5", "-2.5"] + FIT) == 2
    assert "rotated by" in capsys.readouterr().err
    # the lens outside every frame; the wrong number of positions; --pm without a sky position
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(a), str(b), "--lens-pix", "40.5", "0.5"] + FIT) == 2
    assert "outside every frame" in capsys.readouterr().err
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(a), str(b), "--lens-pix", "2.5", "-2.5", "--lens-pix", "1.5", "1.5",
                 "--lens-pix", "0.5", "0.5"] + FIT) == 2
    assert "one lens position for all or one each" in capsys.readouterr().err
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(a), "--lens-pix", "2.5", "-2.5", "--pm-mas-yr", "1", "1"] + FIT) == 2
    assert "give --lens-radec" in capsys.readouterr().err
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(a), "--lens-radec", ra, dec, "--pm-mas-yr", "1", "1"] + FIT) == 2
    assert "--pos-epoch" in capsys.readouterr().err
    # one PSF for frames of different bands
    j, k = tmp_path / "j.fits", tmp_path / "k.fits"
    _sim(j, (2.5, -2.5), T1, 4, ["--filter", "J"])
    _sim(k, (2.5, -2.5), T2, 5, ["--filter", "K"])
    psf = tmp_path / "psf.fits"
    y, x = np.mgrid[-7:8, -7:8]
    hdu = fits.PrimaryHDU(np.exp(-0.5 * (x * x + y * y) / 1.5**2))
    hdu.header["PSFSCALE"] = 0.002
    hdu.writeto(psf)
    capsys.readouterr()
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(j), str(k), "--lens-pix", "2.5", "-2.5", "--psf", str(psf)] + FIT) == 2
    assert "different bands" in capsys.readouterr().err


def test_the_pulsar_from_the_catalogue_places_the_lens(psrcat_subset, tmp_path, capsys):
    """--pulsar J0437-4715 --psrcat: a frame centred 10 mas east and 10 mas north of where
    the catalogue puts the pulsar on the frame's date sees it at (+2.5, -2.5) px."""
    from astropy.time import Time

    from nsmass.observation.ephemeris import from_psrcat

    db = psrcat_subset
    eph = from_psrcat("J0437-4715", db)
    t = Time(T1, scale="utc")
    c = eph.position(t)
    centre = c.spherical_offsets_by(10 * u.mas, 10 * u.mas)  # east, north
    path = tmp_path / "psr.fits"
    assert main(["simulate", "--lens-pix", "2.5", "-2.5", "--out", str(path), "--radec", repr(float(centre.ra.deg)),
                 repr(float(centre.dec.deg)), "--date-obs", T1] + TINY) == 0
    capsys.readouterr()
    res, err = _scan(capsys, ["scan", "--source", "shapelets", "--method", "fast", str(path), "--pulsar", "J0437-4715", "--psrcat", str(db)] + FIT)
    np.testing.assert_allclose(res["frames"][0]["lens_pix"], [2.5, -2.5], atol=0.01)
    assert res["lens"]["name"] == "J0437-4715" and "psrcat" in res["lens"]["origin"]
    # timing errors at the frame's epoch (6 uas + 2 uas/yr x 18 yr) (+) the 1-mas frame tie = 0.25 px,
    # which the fixed-lens scan says it leaves out
    ex, ey = res["frames"][0]["lens_err_mas"]
    assert 1.0 <= ex < 1.01 and 1.0 <= ey < 1.01
    assert any("0.25 pixels" in w and "nsmass sample" in w for w in res["warnings"])
    # the same pulsar from a timing solution read by PINT lands on the same pixel
    par = tmp_path / "j0437.par"
    par.write_text("PSRJ J0437-4715\nRAJ 04:37:15.8961737 1 0.0000006\nDECJ -47:15:09.110714 1 0.000007\n"
                   "PMRA 121.4385 1 0.002\nPMDEC -71.4754 1 0.002\nPX 6.37 1 0.09\nPOSEPOCH 54500\n"
                   "PEPOCH 54500\nF0 173.6879458121843 1\nUNITS TDB\n")
    by_par, _ = _scan(capsys, ["scan", "--source", "shapelets", "--method", "fast", str(path), "--par", str(par)] + FIT)
    np.testing.assert_allclose(by_par["frames"][0]["lens_pix"], res["frames"][0]["lens_pix"], atol=1e-6)
    assert "PINT" in by_par["lens"]["origin"]
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(path), "--pulsar", "J9999+9999", "--psrcat", str(db)] + FIT) == 2
    assert "not in the catalogue" in capsys.readouterr().err
    assert math.isfinite(res["best"]["theta_e"])


def test_reproduce_epochs_quick_realisations_are_the_documented_draws(tmp_path, capsys):
    """Realisation i, frame k is Poisson(model + sky) with fold_in(fold_in(PRNGKey(seed), i), k),
    the model from the simulator's own J-band route: realisation 0 of the lensed + unlensed
    configuration redrawn and refitted by hand (simulate + JointLikelihood through the J
    PSF) -- a check of the study's seeds and wiring, not of the joint fit, whose numbers are
    checked against numpy in tests/inference/test_joint.py."""
    import jax

    from nsmass.observation.exposure import Exposure
    from nsmass.studies.epochs import _j_band, epoch_frames
    from nsmass.inference.joint import JointLikelihood
    from nsmass.model.instrument import Instrument
    from nsmass.model.simulate import SourceProfile, simulate
    from nsmass.studies.paper import QUICK

    out = tmp_path / "ep"
    assert main(["reproduce", "epochs", "--quick", "--realizations", "1", "--chunk", "1", "--sources", "paper",
                 "--configs", "unlensed", "--seed", "3", "--out", str(out), "--no-progress"]) == 0
    assert "one lensed + one unlensed frame" in capsys.readouterr().out
    res = json.loads((out / "epochs.json").read_text())
    row = res["rows"][0]
    assert row["config"] == "unlensed" and row["n"] == 1 and (out / "epochs.png").exists()
    assert [f["photons"] for f in row["frames"]] == [1.75e6, 1.75e6]
    frames = epoch_frames("unlensed", SourceProfile(), quick=True)
    key = jax.random.fold_in(jax.random.PRNGKey(3), 0)
    ex = [Exposure.from_observation(simulate(cfg, jax.random.fold_in(key, k), psf=_j_band))
          .with_psf(_j_band(cfg.grid.pixscale / 2)) for k, cfg in enumerate(frames)]
    assert all(Instrument(e.grid, e.psf).supersample == 2 for e in ex)
    jl = JointLikelihood.from_exposures(ex, QUICK["basis"], [f.lens_pix for f in frames], theta_e_max=0.02)
    fit = jl.best_fit(0.002, 0.02)
    assert row["best"][0] == pytest.approx(fit.theta_e, abs=0.01 * fit.sigma_laplace)
    # a rerun finds the campaign done and does not refit it
    assert main(["reproduce", "epochs", "--quick", "--realizations", "1", "--sources", "paper", "--configs",
                 "unlensed", "--seed", "3", "--out", str(out), "--no-progress"]) == 0
    assert main(["reproduce", "epochs", "--quick", "--configs", "mu200", "--out", str(out)]) == 2
    assert "unknown --configs mu200" in capsys.readouterr().err


def test_sample_two_epochs_from_the_command_line(epochs, tmp_path, capsys):
    """`sample A B` (collapsed, lens fixed in each frame): theta_E's posterior is the joint
    scan's curve (mean within 0.5 sd of its best fit, sd within 20 % of its curvature error);
    the NetCDF carries both frames' geometry and the lens positions with a frame dimension."""
    import arviz as az

    a, b, _, lens2 = epochs
    lens = ["--lens-pix", "2.5", "-2.5", "--lens-pix", repr(lens2[0]), repr(lens2[1])]
    post = tmp_path / "post.nc"
    assert main(["sample", str(a), str(b)] + lens + ["--distance-pc", "200", "--distance-err", "20pc",
                 "--model", "collapsed", "--nmax", "5", "--beta", "0.015", "--warmup", "100", "--samples", "200",
                 "--chains", "1", "--no-progress", "--out", str(post)]) == 0
    out = capsys.readouterr().out
    assert "lens_x[2]" in out and "2 frames" in out
    scan, _ = _scan(capsys, ["scan", "--source", "shapelets", "--method", "fast", str(a), str(b)] + lens + FIT)
    idata = az.from_netcdf(post)
    p = idata.posterior
    assert p["lens_x"].dims == ("chain", "draw", "frame")
    geo = json.loads(p.attrs["nsmass_frames_geometry"])
    assert [g["epoch_utc"][:10] for g in geo] == ["2026-01-10", "2026-09-10"]
    assert p.attrs["nsmass_distance_prior"] == "gaussian 200 +- 20 pc (command line)"
    t = p["theta_e"].values.ravel()
    assert abs(t.mean() - scan["best"]["theta_e"]) < 0.5 * t.std()
    assert t.std() == pytest.approx(scan["best"]["sigma_laplace"], rel=0.2)


def test_sample_ties_the_lens_positions_and_samples_registration_offsets(epochs, tmp_path, capsys):
    """`sample A B --lens-radec --pm-mas-yr ... --registration-err-mas`: the lens prior of the
    two frames is one covariance -- for a position known exactly at POSEPOCH, the common
    frame tie (1 mas) plus each frame's own --lens-err (0.5 mas), by hand
    (tie^2 + own^2 [same frame]) / (4 mas)^2 -- stored with the posterior, and frame 2's
    registration offset is sampled (dimension ``frame_reg``)."""
    import arviz as az

    a, b, radec, _ = epochs
    post = tmp_path / "tied.nc"
    argv = ["sample", str(a), str(b), "--lens-radec", *radec, "--pm-mas-yr", *map(str, PM), "--pos-epoch", T1,
            "--frame-tie-mas", "1", "--lens-err", "0.5mas", "--registration-err-mas", "2", "--distance-pc", "200",
            "--distance-err", "20pc", "--model", "full", "--nmax", "3", "--beta", "0.015", "--warmup", "30",
            "--samples", "30", "--chains", "1", "--no-progress", "--ppc-draws", "0", "--out", str(post)]
    assert main(argv) == 0, capsys.readouterr().err
    err = capsys.readouterr().err
    assert "tied by its timing errors" in err and "registration: frames 2..2" in err
    p = az.from_netcdf(post).posterior
    prior = json.loads(p.attrs["nsmass_frames_prior"])
    same, other = (1.0 + 0.25) / 16.0, 1.0 / 16.0
    want = np.array([[same, other, 0, 0], [other, same, 0, 0], [0, 0, same, other], [0, 0, other, same]])
    np.testing.assert_allclose(prior["lens_cov"], want, rtol=1e-5, atol=1e-7)  # (finite differences through the WCS)
    assert prior["registration_sigma_pix"] == [0.5] and prior["registration_moves_lens"] is True
    assert p["reg_x"].dims == ("chain", "draw", "frame_reg") and p["lens_x"].dims == ("chain", "draw", "frame")
    # one frame has nothing to register against
    assert main(["sample", str(a), "--lens-pix", "2.5", "-2.5", "--registration-err-mas", "2", "--out",
                 str(tmp_path / "x.nc")]) == 2
    assert "needs several frames" in capsys.readouterr().err


# ``main(argv)`` for each argv of a JSON list, in one process: [exit code, stdout, stderr] each
_CHILD = """
import contextlib, io, json, sys
from nsmass.cli import main
runs = []
for argv in json.loads(sys.argv[1]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    runs.append([rc, out.getvalue(), err.getvalue()])
print(json.dumps(runs))
"""


def test_scan_fits_the_registration_offsets(tmp_path, capsys):
    """`scan A B --registration-err-mas 2`: frame 2's galaxy simulated (0.9, -0.6) pixels off
    the registration (the simulator's own analytic galaxy moved, the lens where --lens-pix
    puts it): the fitted offset is the simulated one within 3 of its errors, theta_E with
    the offsets fitted is within 3 sigma of the truth and closer than the registered fit,
    and marginalising the offsets can only widen theta_E's error.  The scans run in a child
    process (both in one, so the second reuses the first's compiled programs): in the
    suite's own process, after the earlier tests, a later test's XLA compilation died of a
    segmentation fault (not reproduced in smaller runs; see tests/conftest.py)."""
    import subprocess
    import sys

    import jax

    def scans(*argvs):
        p = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(argvs)], capture_output=True, text=True,
                           timeout=600)
        assert p.returncode == 0, p.stderr
        runs = json.loads(p.stdout.splitlines()[-1])
        for rc, _, err in runs:
            assert rc == 0, err
        return [(json.loads(out), err) for _, out, err in runs]

    from nsmass.observation.io import write_fits
    from nsmass.model.pixels import PixelGrid
    from nsmass.model.simulate import SimulationConfig, SourceProfile, simulate

    grid, reg, lens = PixelGrid(21, 21, 0.004), (0.9, -0.6), [(2.5, -2.5), (1.5, -1.5)]
    paths = []
    for k, (z, off) in enumerate(zip(lens, [(0.0, 0.0), reg])):
        cfg = SimulationConfig(theta_e=0.006, lens_pix=z, grid=grid, photons=2e6,
                               source=SourceProfile(cx=off[0] * 0.004, cy=off[1] * 0.004))
        obs = simulate(cfg, jax.random.PRNGKey(10 + k))
        paths.append(tmp_path / f"f{k}.fits")
        write_fits(paths[-1], obs["image"], obs["variance"], 0.004)
    argv = ["scan", "--source", "shapelets", "--method", "fast", *map(str, paths), "--lens-pix", "2.5", "-2.5", "--lens-pix", "1.5", "-1.5", "--grid", "0.003",
            "0.01", "5", "--nmax", "8", "--beta", "0.02", "--json", "--no-progress"]
    (res, err), (plain, _) = scans(argv + ["--registration-err-mas", "2"], argv)
    r = res["registration"]
    assert "frame 2 offset" in err and r["sigma_pix"] == [0.5] and r["moves_lens"] is False
    (rx, ry), (ex, ey) = r["offsets_pix"][0], r["offsets_err_pix"][0]
    assert 0.01 < ex < 0.1 and abs(rx - reg[0]) < 3 * ex and abs(ry - reg[1]) < 3 * ey
    best = res["best"]
    assert abs(best["theta_e"] - 0.006) < 3 * best["sigma_laplace"]
    assert abs(best["theta_e"] - 0.006) < abs(r["theta_e_registered"] - 0.006)
    assert r["sigma_theta_e_marginal"] >= 0.99 * best["sigma_laplace"]
    assert plain["registration"] is None and plain["best"]["theta_e"] == pytest.approx(r["theta_e_registered"], rel=1e-9)
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(paths[0]), "--lens-pix", "2.5", "-2.5", "--grid", "0.003", "0.01", "5",
                 "--registration-err-mas", "2"]) == 2
    assert "needs several frames" in capsys.readouterr().err
