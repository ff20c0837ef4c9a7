"""Benchmark: ``nsmass scan --source pixels`` on the default scan benchmark's images.

    .venv/bin/python benchmarks/bench_pixels_scan.py 41 [71] [--repeat N]

The images, the command and the timing are ``bench_default_scan.py``'s (an AEGIS galaxy through
the 30-m H PSF at 0.8 mas, a fresh process, compilation cache off), with ``--source pixels``.
Issue 43's targets for a default: 41 x 41 <= 30 s, 71 x 71 <= 90 s, each <= 4 GiB.  Writes
``benchmarks/results/pixels_scan.json`` and ``.md``.
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
import bench_default_scan as base  # noqa: E402


def markdown(rows):
    lines = ["# `nsmass scan --source pixels` of a real galaxy through an AO PSF given at 0.8 mas", "",
             "Written by `benchmarks/bench_pixels_scan.py` (do not edit by hand): the images and timing of "
             "`bench_default_scan.py`, with `--source pixels`. Targets for a default (issue 43): 41 x 41 <= 30 s, "
             "71 x 71 <= 90 s, each <= 4 GiB. 'reference': the machine's speed just before the run (lower is faster).",
             "", "| image | wall [s] (fastest; slowest of n) | CPU [s] | peak RSS [GiB] | mesh vertices | PSF cell [mas] | "
             "theta_E (true 0.010) | reference [s] |", "|---|---|---|---|---|---|---|---|"]
    for r in rows.values():
        spread = f" ({r['wall_s_slowest']:.0f} of {r['repeats']})" if r.get("repeats", 1) > 1 else ""
        lines.append(f"| {r['npix']} x {r['npix']} | {r['wall_s']:.0f}{spread} | {r['cpu_s']:.0f} | "
                     f"{r['max_rss_gib']:.2f} | {r['vertices']} | {r['psf_sampling_mas']:.2f} | "
                     f"{r['theta_e']:.5f} +- {r['sigma']:.5f} | {r['machine_reference_s']:.2f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    base.measure("pixels_scan", markdown, ["--source", "pixels"])
