"""Benchmark: a default ``nsmass scan`` (no flags beyond image, lens and grid) of a real galaxy
through an AO PSF given at 0.8 mas -- wall time and peak memory of the whole command.

    .venv/bin/python benchmarks/bench_default_scan.py 41 [71] [--repeat N]

Each size: one AEGIS galaxy (F814W, index 1) rendered by lenstronomy (not timed) through the
30-m H PSF (Strehl 0.58 + Moffat halo) at 0.8 mas, written with that PSF in its FITS file; then
``nsmass scan IMAGE --lens-pix 2.5 -2.5 --grid 0.004 0.016 13 --json`` in a fresh process
(the persistent compilation cache off), its wall time and maximum resident set measured; ``N``
times (default 2) and the fastest kept, with the slowest beside it: this shared machine's speed
varies by tens of per cent from minute to minute.
Writes ``benchmarks/results/default_scan.json`` and the table ``benchmarks/results/default_scan.md``.
"""

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def image(npix, path):
    import jax

    jax.config.update("jax_enable_x64", True)
    from nsmass.observation.io import write_fits
    from nsmass.studies.realgal import PIX, SKY, _stamp, band_psf
    from nsmass.studies.render import render_lensed, stamp_source

    stamp, _ = _stamp(ROOT / "tests" / "data" / "galaxies", "F814w", 1)
    psf = band_psf("H", PIX / 5)
    img = render_lensed(stamp_source(stamp, 0.25), 0.010, (2.5 * PIX, -2.5 * PIX), npix=npix, pixscale=PIX,
                        kernel=psf.kernel, supersample=5)
    mu = img / img.sum() * 2e6 * (npix / 41) ** 2
    counts = np.random.default_rng(1).poisson(mu + SKY).astype(float)
    write_fits(path, counts - SKY, mu + SKY, PIX, psf=psf)


def machine_reference():
    """Seconds of a fixed numpy workload (40 rfft2 of 16 x 288 x 288, one thread, the fastest
    of 3) just before a run: the machine's speed at that moment, so that tables measured in
    its fast and slow phases can be compared (a scan's time scales with it roughly)."""
    x = np.random.default_rng(0).normal(size=(16, 288, 288))
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(40):
            np.fft.rfft2(x)
        best = min(best, time.perf_counter() - t0)
    return best


def run(npix, extra=()):
    """One timed ``nsmass scan`` of the ``npix`` image (``extra``: flags after the default's)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"real{npix}.fits"
        image(npix, path)
        ref = machine_reference()
        cmd = [sys.executable, "-m", "nsmass", "scan", str(path), "--lens-pix", "2.5", "-2.5", "--grid", "0.004",
               "0.016", "13", "--json", "--no-progress", *extra]
        t0 = time.time()
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        p = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "NSMASS_JAX_CACHE": "off"})
        wall = time.time() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if p.returncode:
            raise SystemExit(p.stderr)
        out = json.loads(p.stdout)
        return {"npix": npix, "wall_s": wall, "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
                "max_rss_gib": after.ru_maxrss / 2**20, "theta_e": out["best"]["theta_e"],
                "sigma": out["best"]["sigma_laplace"], "reduced_chi2": out["best"]["reduced_chi2"],
                "nmax": out["nmax"], "coefficients": None if out["nmax"] is None else (out["nmax"] + 1) * (out["nmax"] + 2) // 2,
                "vertices": (out.get("pixels") or {}).get("mesh", {}).get("vertices"),
                "method": out["method"], "psf_sampling_mas": 1e3 * out["psf_sampling"][0]["scale"],
                "warnings": out["warnings"], "machine_reference_s": ref}


def markdown(rows):
    """The table of ``default_scan.md`` from the rows of ``default_scan.json``."""
    lines = ["# A default `nsmass scan` of a real galaxy through an AO PSF given at 0.8 mas", "",
             "Written by `benchmarks/bench_default_scan.py` (do not edit by hand): the whole command in a fresh "
             "process, compilation cache off, this project's 2-core machine. Targets (issue 28): 41 x 41 in <= 20 s, "
             "71 x 71 in <= 60 s and <= 4 GiB. The machine's speed swings by tens of per cent from minute to minute: "
             "'reference' is a fixed numpy FFT workload timed just before the fastest run (lower is faster; a rough indicator: the scan does not follow it closely).", "",
             "| image | wall [s] (fastest; slowest of n) | CPU [s] | peak RSS [GiB] | n_max (K) | path | PSF cell [mas] | "
             "theta_E (true 0.010) | reference [s] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows.values():
        spread = f" ({r['wall_s_slowest']:.0f} of {r['repeats']})" if r.get("repeats", 1) > 1 else ""
        lines.append(f"| {r['npix']} x {r['npix']} | {r['wall_s']:.0f}{spread} | {r['cpu_s']:.0f} | {r['max_rss_gib']:.2f} | "
                     f"{r['nmax']} ({r['coefficients']}) | {r['method']} | {r['psf_sampling_mas']:.2f} | "
                     f"{r['theta_e']:.5f} +- {r['sigma']:.5f} | "
                     + (f"{r['machine_reference_s']:.2f} |" if "machine_reference_s" in r else "— |"))
    return "\n".join(lines) + "\n"


def measure(name, markdown, extra=(), argv=None):
    """The command line of this benchmark and its variants: time ``run`` on each size (``--repeat``
    times, the fastest kept with the slowest beside it) and write ``benchmarks/results/NAME.json``
    and its table ``markdown(rows)`` (``.md``), atomically."""
    import argparse

    from nsmass.observation.io import atomic_write_text

    ap = argparse.ArgumentParser()
    ap.add_argument("sizes", nargs="*", type=int, default=[41])
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args(argv)
    res_path = ROOT / "benchmarks" / "results" / f"{name}.json"
    rows = json.loads(res_path.read_text()) if res_path.exists() else {}
    for n in a.sizes:
        runs = [run(n, extra) for _ in range(max(1, a.repeat))]
        rows[str(n)] = min(runs, key=lambda r: r["wall_s"]) | {"repeats": len(runs),
                                                              "wall_s_slowest": max(r["wall_s"] for r in runs)}
        print(rows[str(n)], flush=True)
    atomic_write_text(res_path, json.dumps(rows, indent=1) + "\n")
    text = markdown(rows)
    atomic_write_text(res_path.with_suffix(".md"), text)
    print(text)


if __name__ == "__main__":
    measure("default_scan", markdown)
