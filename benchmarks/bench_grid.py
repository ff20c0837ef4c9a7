"""nsmass grid on Dask: 2 workers vs 1 on this machine, the per-task overhead, and what the
JIT compile costs per worker and configuration.

A 40-task grid (2 configurations x 1280 realisations, 64 per task, ~1 s each; 31 x 31
pixels, 81 shapelets, sigma^2 = raw counts).  Run 1 (2 workers, an empty compilation cache) measures the
compiles: every task reports whether it compiled and its in-task time.  Runs 2 and 3 (1 and
2 workers) start from the warm on-disk cache, as any second run of a grid does, and give the
speed-up; the cluster start-up is timed separately.  Nothing else may run meanwhile.

    .venv/bin/python benchmarks/bench_grid.py [--out results.json]
"""

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

SPEC = """realizations = 1280
chunk = 64
seed = 0
[grid]
theta_e = [0.006, 0.01]
lens_pix = [[2.5, -2.5]]
[image]
npix = 31
beta = 0.02
nmax = 8
"""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    os.environ["NSMASS_JAX_CACHE"] = tempfile.mkdtemp(prefix="bench-grid-cache-")
    import nsmass

    nsmass.enable_x64()
    nsmass.enable_compilation_cache()
    from nsmass.forecast import ResultStore, run_grid
    from nsmass.forecast.run import dask_client
    from nsmass.forecast.spec import parse_grid_spec
    import tomllib

    grid = parse_grid_spec(tomllib.loads(SPEC))
    work = Path(tempfile.mkdtemp(prefix="bench-grid-"))
    out = {}
    t0 = time.perf_counter()
    with dask_client(None, 2, quiet=True):
        pass
    out["cluster_start_s_2_workers"] = time.perf_counter() - t0

    def run(name, workers):
        store = ResultStore(work / name, grid)
        t = time.perf_counter()
        s = run_grid(grid, store, workers=workers, progress=False)
        s["wall_s"] = time.perf_counter() - t
        return s

    cold = run("cold2", 2)
    one = run("warm1", 1)
    two = run("warm2", 2)
    n = cold["tasks"]
    out.update({
        "tasks": n,
        "cold_2_workers": {k: cold[k] for k in ("wall_s", "compiles", "task_seconds")},
        "warm_1_worker_wall_s": one["wall_s"], "warm_2_workers_wall_s": two["wall_s"],
        "speedup_2_vs_1": one["wall_s"] / two["wall_s"],
        "speedup_2_vs_1_excluding_cluster_start": (one["wall_s"] - out["cluster_start_s_2_workers"] / 2)
        / (two["wall_s"] - out["cluster_start_s_2_workers"]),
        # what each task spends outside its own computation: wall x workers - in-task time, per task
        "overhead_per_task_s_1_worker": (one["wall_s"] - one["task_seconds"]) / n,
        "task_seconds_warm_1_worker": one["task_seconds"] / n,
        # the same tasks' in-task time with two workers side by side: > the 1-worker time when
        # the two cores slow each other down (memory bandwidth, a shared host)
        "task_seconds_warm_2_workers": two["task_seconds"] / n,
        "compiles_warm_2_workers": two["compiles"],
    })
    # the compile: tasks that compiled vs those that did not, in the cold run (in-task time)
    out["compile_extra_s_per_compile"] = (cold["task_seconds"] - cold["tasks"] * one["task_seconds"] / n) / max(
        1, cold["compiles"])
    print(json.dumps(out, indent=2))
    if a.out:
        from _results import write_results

        write_results(a.out, out, markdown)


def markdown(res):
    """``grid.md``: one run's ``grid.json``."""
    md = ["# Forecast grids on Dask", "",
          f"Written by `benchmarks/bench_grid.py` (do not edit by hand) from `grid.json`: a {res['tasks']}-task grid "
          "(2 configurations x 1280 realisations, 64 per task, 31 x 31 pixels, 81 shapelets).", "",
          "| measure | value |", "|---|---|",
          f"| wall, 1 worker (warm compilation cache) | {res['warm_1_worker_wall_s']:.1f} s |",
          f"| wall, 2 workers (warm) | {res['warm_2_workers_wall_s']:.1f} s |",
          f"| 2 workers vs 1 | {res['speedup_2_vs_1']:.2f}x ({res['speedup_2_vs_1_excluding_cluster_start']:.2f}x without "
          "the cluster start) |",
          f"| cluster start, 2 workers | {res['cluster_start_s_2_workers']:.1f} s |",
          f"| one task alone, 1 worker | {res['task_seconds_warm_1_worker']:.2f} s |",
          f"| one task, 2 workers side by side | {res['task_seconds_warm_2_workers']:.2f} s |",
          f"| overhead per task (scheduling, transfer, the Parquet write) | {res['overhead_per_task_s_1_worker']:.2f} s |",
          f"| compilations, 2 workers (warm / cold) | {res['compiles_warm_2_workers']} / "
          f"{res['cold_2_workers']['compiles']} |",
          f"| cost of one compilation from an empty cache | {res['compile_extra_s_per_compile']:.1f} s |",
          f"| wall, 2 workers, cold cache | {res['cold_2_workers']['wall_s']:.1f} s |",
          "", f"The two cores' ceiling for this work: {res['task_seconds_warm_1_worker'] * 2 / res['task_seconds_warm_2_workers']:.2f}x "
          "(twice the one-worker task time over the side-by-side one); the scheduling reaches "
          f"{res['speedup_2_vs_1'] / (res['task_seconds_warm_1_worker'] * 2 / res['task_seconds_warm_2_workers']):.0%} of it."]
    return "\n".join(md) + "\n"


if __name__ == "__main__":
    main()
