"""Forecast grids on Dask (issue 11): ``nsmass grid`` on an embedded LocalCluster of 2
workers and on a real ``dask scheduler`` with two ``dask worker`` processes started here on
127.0.0.1 equals the serial run -- and the plain ``run_campaign`` of each configuration -- bit
for bit; a rerun computes only the missing chunks; ``mc --scheduler`` gives the same numbers;
bad specs, another grid's folder and an unreachable scheduler stop with exit 2."""

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nsmass.cli import main
from nsmass.forecast import ResultStore, read_grid_spec
from nsmass.inference.montecarlo import run_campaign

SPEC = """realizations = 4
chunk = 2
seed = 3
[grid]
theta_e = [0.006, 0.01]
lens_pix = [[2.5, -2.5]]
[image]
npix = 15
beta = 0.015
nmax = 3
"""
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("grid") / "spec.toml"
    p.write_text(SPEC)
    return p


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1 (their own CLI;
    without nannies: a nanny is one more Python process per worker, ~5 s of CPU each here)."""
    d = tmp_path_factory.mktemp("dask")
    sf = d / "scheduler.json"
    env = dict(os.environ)
    common = dict(cwd=d, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(sf)], **common)]
    for _ in range(60):
        if sf.exists() and sf.stat().st_size > 0:
            break
        time.sleep(0.5)
    address = json.loads(sf.read_text())["address"]
    for _ in range(2):
        procs.append(subprocess.Popen([str(BIN / "dask"), "worker", address, "--nworkers", "1", "--nthreads", "1",
                                       "--no-nanny", "--host", "127.0.0.1", "--no-dashboard"], **common))
    from distributed import Client

    with Client(address, timeout="30s") as c:
        c.wait_for_workers(2, timeout=60)
    yield address
    for p in procs[::-1]:  # each worker, then the scheduler: a worker without a nanny
        p.terminate()      # closes at once while its scheduler is still there to hear it
        p.wait(timeout=30)


def _stored(out, spec_file):
    grid = read_grid_spec(spec_file)
    store = ResultStore(out, grid)
    return {grid.campaign(p).digest(): store.read(grid.campaign(p).digest()) for p in grid.points()}, grid


def _grid(capsys, spec_file, out, *extra, progress=False):
    argv = ["grid", str(spec_file), "--out", str(out), *extra] + ([] if progress else ["--no-progress"])
    assert main(argv) == 0, capsys.readouterr().err
    err = capsys.readouterr().err
    run = json.loads((Path(out) / "run.json").read_text())
    return (run, err) if progress else run


def test_grid_on_dask_equals_the_serial_run_bit_for_bit(spec_file, dask_cluster, tmp_path, capsys):
    serial = _grid(capsys, spec_file, tmp_path / "serial", "--serial")
    assert (serial["tasks"], serial["skipped"]) == (4, 0)
    ref, grid = _stored(tmp_path / "serial", spec_file)
    # the serial grid is run_campaign of each configuration, realisation by realisation
    for p in grid.points():
        spec = grid.campaign(p)
        res = run_campaign(spec, grid.realizations, batch=grid.chunk, progress=False)
        idx, best, f, h = ref[spec.digest()]
        np.testing.assert_array_equal(idx, np.arange(4))
        np.testing.assert_array_equal(best, res.best)
        np.testing.assert_array_equal(h, res.curvature)
    # the embedded cluster (one worker process: that tasks spread over several workers and
    # still give the serial numbers is the remote cluster's check below) says what it started
    # and where its dashboard is (bokeh is in the lock), and shows progress
    local, err = _grid(capsys, spec_file, tmp_path / "local", "--workers", "1", progress=True)
    assert re.search(r"local Dask cluster of 1 worker process; dashboard: http://127\.0\.0\.1:\d+/status", err), err
    assert "grid chunks" in err
    remote = _grid(capsys, spec_file, tmp_path / "remote", "--scheduler", dask_cluster)
    for run, name, workers in ((local, "local", 1), (remote, "remote", 2)):
        got, _ = _stored(tmp_path / name, spec_file)
        assert run["tasks"] == 4 and len(run["worker_pids"]) == workers  # every worker took tasks
        assert run["compiles"] <= 2 * len(grid.points())  # once per worker and configuration at most
        for k in ref:
            for a, b in zip(ref[k], got[k]):
                np.testing.assert_array_equal(a, b)
    table = (tmp_path / "local" / "summary.csv").read_text().splitlines()
    assert table[0].startswith("config,theta_e,lens_x") and len(table) == 3
    assert (tmp_path / "local" / "map.png").stat().st_size > 0


def test_summary_numbers_by_hand(tmp_path, capsys):
    """summary.csv's sigma/theta, bias, bias_se and mass error from the stored fits, by numpy
    (the 16-84 half range / truth; mean - truth; over sd/sqrt(n); hypot(2 sigma/theta, 0.1))."""
    import csv

    spec = tmp_path / "spec.toml"
    spec.write_text("distance_rel_err = 0.1\n" + SPEC)
    _grid(capsys, spec, tmp_path / "out", "--serial")
    ref, grid = _stored(tmp_path / "out", spec)
    rows = list(csv.DictReader((tmp_path / "out" / "summary.csv").open()))
    from nsmass.inference.rules import RULES

    assert json.loads((tmp_path / "out" / "run.json").read_text())["rules"] == RULES
    assert len(rows) == len(grid.points()) == 2
    for r in rows:
        _, best, _, _ = ref[r["config"]]
        t = float(r["theta_e"])
        p16, p84 = np.percentile(best, [16, 84])
        sig = (p84 - p16) / 2 / t
        bias = best.mean() - t
        assert float(r["sigma_rel"]) == pytest.approx(sig, rel=1e-9)
        assert float(r["bias"]) == pytest.approx(bias, rel=1e-9, abs=1e-15)
        assert float(r["bias_se"]) == pytest.approx(bias / (best.std(ddof=1) / np.sqrt(best.size)), rel=1e-9)
        assert float(r["mass_rel"]) == pytest.approx(np.hypot(2 * sig, 0.1), rel=1e-9)
        assert int(r["n"]) == 4


def test_a_rerun_computes_only_the_missing_chunks(spec_file, tmp_path, capsys):
    out = tmp_path / "g"
    _grid(capsys, spec_file, out, "--serial")
    before, grid = _stored(out, spec_file)
    chunks = sorted((out / "results").rglob("*.parquet"))
    assert len(chunks) == 4
    chunks[1].unlink()
    again = _grid(capsys, spec_file, out, "--serial")
    assert (again["tasks"], again["skipped"]) == (1, 3)
    after, _ = _stored(out, spec_file)
    for k in before:
        for a, b in zip(before[k], after[k]):
            np.testing.assert_array_equal(a, b)
    assert _grid(capsys, spec_file, out, "--serial")["tasks"] == 0


def test_mc_on_a_scheduler_gives_the_serial_numbers(dask_cluster, capsys):
    argv = ["mc", "--theta-e", "0.006", "--npix", "15", "--nmax", "3", "--beta", "0.015", "--realizations", "5",
            "--chunk", "2", "--seed", "4", "--json", "--no-progress"]
    assert main(argv) == 0
    serial = json.loads(capsys.readouterr().out)
    assert main(argv + ["--scheduler", dask_cluster]) == 0
    assert json.loads(capsys.readouterr().out)["best"] == serial["best"]


@pytest.mark.parametrize("text, message", [
    (SPEC.replace("chunk = 2", "chunks = 2"), "unknown key(s) chunks"),
    (SPEC.replace("[grid]", "[grid]\nwavelength = [1.2]"), "unknown key(s) in [grid]: wavelength"),
    (SPEC.replace("nmax = 3", "n_max = 3"), "unknown key(s) in [image]: n_max"),
    (SPEC.replace("theta_e = [0.006, 0.01]", "theta_e = [0.006, -0.01]"), "grid.theta_e[1] must be > 0"),
    (SPEC.replace("lens_pix = [[2.5, -2.5]]", "lens_pix = [[2.0, -2.0]]"), "pixel centre"),
    (SPEC.replace("[grid]", "[grid]\npsf = ['H']"), "grid.psf[0] = 'H' is not a PSF preset"),
    (SPEC.replace("realizations = 4", "realizations = 2.5"), "realizations must be an integer"),
    ("[grid\n", "is not valid TOML"),
])
def test_bad_grid_specs_name_the_key(tmp_path, capsys, text, message):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    assert main(["grid", str(p), "--out", str(tmp_path / "out"), "--serial"]) == 2
    assert message in capsys.readouterr().err


def test_another_grids_folder_and_an_unreachable_scheduler_are_refused(spec_file, tmp_path, capsys):
    out = tmp_path / "g"
    _grid(capsys, spec_file, out, "--serial")
    other = tmp_path / "other.toml"
    other.write_text(SPEC.replace("seed = 3", "seed = 4"))
    assert main(["grid", str(other), "--out", str(out), "--serial"]) == 2
    assert "results of a different grid" in capsys.readouterr().err
    t0 = time.perf_counter()
    assert main(["grid", str(spec_file), "--out", str(tmp_path / "h"), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert "could not reach the Dask scheduler" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 40  # the 10-s time-out, not a hang


def test_a_worker_killed_mid_run_loses_nothing(spec_file, dask_cluster, tmp_path, capsys):
    """A third worker (no nanny: its PID is the worker) joins; once it holds grid tasks it is
    killed (SIGKILL).  The scheduler reassigns its tasks: every realisation is stored once,
    equal to the serial run."""
    import signal
    import threading

    from distributed import Client

    more = tmp_path / "more.toml"
    more.write_text(SPEC.replace("realizations = 4", "realizations = 16"))
    w3 = subprocess.Popen([str(BIN / "dask"), "worker", dask_cluster, "--nworkers", "1", "--nthreads", "1",
                           "--no-nanny", "--host", "127.0.0.1", "--no-dashboard"], env=dict(os.environ),
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    killed = {}
    with Client(dask_cluster, timeout="30s") as c:
        c.wait_for_workers(3, timeout=60)
        addr = next(w for w, pid in c.run(os.getpid).items() if pid == w3.pid)
        rc = {}
        t = threading.Thread(target=lambda: rc.setdefault("rc", main(["grid", str(more), "--out", str(tmp_path / "k"),
                                                                       "--scheduler", dask_cluster, "--no-progress"])))
        t.start()
        for _ in range(600):
            if c.processing().get(addr):
                killed["tasks"] = len(c.processing()[addr])
                os.kill(w3.pid, signal.SIGKILL)
                break
            time.sleep(0.05)
        t.join(timeout=300)
    w3.wait(timeout=30)
    assert killed.get("tasks", 0) >= 1 and rc["rc"] == 0
    capsys.readouterr()
    got, grid = _stored(tmp_path / "k", more)
    _grid(capsys, more, tmp_path / "s", "--serial")
    ref, _ = _stored(tmp_path / "s", more)
    for k in ref:
        np.testing.assert_array_equal(got[k][0], np.arange(16))
        for a, b in zip(ref[k], got[k]):
            np.testing.assert_array_equal(a, b)


def test_the_basis_is_a_grid_axis(tmp_path):
    """``nmax``/``beta`` lists in [grid] are axes (4 configurations from 2 x 2, each with its
    own basis); given in both [grid] and [image] they are refused."""
    from nsmass.errors import InputError
    from nsmass.forecast.spec import parse_grid_spec
    import tomllib

    raw = tomllib.loads(SPEC.replace("nmax = 3\n", "").replace("beta = 0.015\n", "")
                        .replace("[grid]", "[grid]\nnmax = [3, 4]\nbeta = [0.015]"))
    grid = parse_grid_spec(raw)
    assert len(grid.points()) == 4
    assert sorted({grid.campaign(p).basis.size for p in grid.points()}) == [16, 25]
    assert len({grid.campaign(p).digest() for p in grid.points()}) == 4
    with pytest.raises(InputError, match="nmax is given in both"):
        parse_grid_spec(tomllib.loads(SPEC.replace("[grid]", "[grid]\nnmax = [3, 4]")))
    with pytest.raises(InputError, match=r"grid.nmax\[0\] must be an integer"):
        parse_grid_spec(tomllib.loads(SPEC.replace("nmax = 3\n", "").replace("[grid]", "[grid]\nnmax = [3.5]")))


def test_a_psf_file_is_a_grid_axis(tmp_path, capsys):
    """``psf = ["g.fits"]`` (relative to the spec): the simulator renders at the file's
    sampling (pixscale/3, 3 x 3 sub-pixels) through it and the fit uses it; realisation 1 of
    the grid equals simulate + fit called by hand on the same draw through the same PSF
    (to 0.02 sigma) -- the grid's wiring of the file into both, not an independent check of
    the fit (that is tests/inference/test_vs_lenstronomy.py and test_psf_fit.py).  An edited file is another grid; missing, effective or badly sampled
    files are refused naming the key."""
    import jax

    from nsmass.observation.exposure import ImageData
    from nsmass.errors import InputError
    from nsmass.inference.fit import LensLikelihood
    from nsmass.observation.io import write_psf
    from nsmass.model.pixels import PixelGrid
    from nsmass.model.psf import PSF
    from nsmass.model.shapelets import ShapeletBasis
    from nsmass.model.simulate import SimulationConfig, simulate

    psf = PSF.gaussian(0.008, 0.004 / 3)
    write_psf(tmp_path / "g.fits", psf)
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC.replace("theta_e = [0.006, 0.01]", 'theta_e = [0.008]\npsf = ["g.fits"]'))
    _grid(capsys, spec, tmp_path / "out", "--serial")
    ref, grid = _stored(tmp_path / "out", spec)
    (point,) = grid.points()
    camp = grid.campaign(point)
    assert camp.sim.supersample == 3 and camp.psf is grid.psf_files["g.fits"]
    np.testing.assert_allclose(camp.psf.kernel, psf.kernel, rtol=1e-12)  # (renormalised on reading)
    idx, best, f, h = ref[camp.digest()]
    cfg = SimulationConfig(theta_e=0.008, lens_pix=(2.5, -2.5), grid=PixelGrid(15, 15, 0.004), supersample=3)
    obs = simulate(cfg, jax.random.fold_in(jax.random.PRNGKey(3), 1), psf=psf)
    data = ImageData.from_observation(obs).with_psf(psf)
    fit = LensLikelihood(data, ShapeletBasis(0.015, 3), (2.5, -2.5)).best_fit(0.2 * 0.008, 2.0 * 0.008)
    assert best[1] == pytest.approx(fit.theta_e, abs=0.02 * fit.sigma_laplace)
    # the same name, another kernel: another grid (its folder refused)
    write_psf(tmp_path / "g.fits", PSF.gaussian(0.009, 0.004 / 3))
    assert read_grid_spec(spec).digest() != grid.digest()
    assert main(["grid", str(spec), "--out", str(tmp_path / "out"), "--serial", "--no-progress"]) == 2
    assert "grid" in capsys.readouterr().err
    from nsmass.forecast.spec import parse_grid_spec
    import tomllib

    def refused(value, match, base=tmp_path):
        raw = tomllib.loads(SPEC.replace("[grid]", f"[grid]\npsf = [{value}]"))
        with pytest.raises(InputError, match=match):
            parse_grid_spec(raw, base=base)

    refused('"nope.fits"', r"grid.psf\[0\] = 'nope.fits' is neither a PSF preset")
    refused('"Jband"', r"grid.psf\[0\] = 'Jband' is not a PSF preset")
    refused("3", r"grid.psf\[0\] must be a PSF preset")
    write_psf(tmp_path / "eff.fits", PSF(PSF.gaussian(0.008, 0.004).kernel, 0.004, "effective", "epsf"))
    refused('"eff.fits"', r"grid.psf\[0\] = 'eff.fits' is an effective PSF")
    write_psf(tmp_path / "odd.fits", PSF.gaussian(0.008, 0.004 / 2.5))
    refused('"odd.fits"', r"grid.psf\[0\] = 'odd.fits'.*not the image pixel scale")
