"""``nsmass grid SPEC.toml --out DIR``: a forecast grid on Dask."""

import sys

from .options import check_output_dir, positive_int

__all__ = ["add_parsers", "cmd_grid"]


def cmd_grid(a):
    from ..forecast import ResultStore, grid_table, plot_map, read_grid_spec, run_grid, write_table
    from ..forecast.run import check_scheduler, require_grid_memory
    from ..inference.rules import BIAS_SE_WARN, RULES
    from ..observation.io import write_json

    check_output_dir(a.out)
    check_scheduler(a.scheduler)  # (before the folder is made)
    grid = read_grid_spec(a.spec)
    require_grid_memory(grid)  # before the folder is made
    store = ResultStore(a.out, grid)  # refuses a folder of another grid before anything runs
    n_cfg = len(grid.points())
    print(f"nsmass grid: {n_cfg} configurations x {grid.realizations} realisations, {grid.chunk} per task "
          f"(digest {grid.digest()})", file=sys.stderr)
    scheduler = "serial" if a.serial else a.scheduler
    try:
        stats = run_grid(grid, store, scheduler=scheduler, workers=a.workers, progress=not a.no_progress)
    except KeyboardInterrupt:
        print(f"nsmass grid: interrupted; the finished chunks are kept in {store.out / 'results'}: rerun the same "
              "command to compute only the rest", file=sys.stderr)
        raise
    rows = grid_table(grid, store)
    write_table(rows, store.out / "summary.csv")
    maps = [plot_map(rows, store.out / "map.png")]
    if grid.distance_rel_err is not None:
        maps.append(plot_map(rows, store.out / "mass_map.png", quantity="mass_rel"))
    write_json(store.out / "run.json", {**stats, "configurations": n_cfg, "realizations": grid.realizations,
                                        "rules": RULES})
    print(f"computed {stats['tasks']} tasks ({stats['skipped']} already stored), {stats['compiles']} compilations on "
          f"{len(stats['worker_pids'])} process(es), {stats['wall_s']:.1f} s", file=sys.stderr)
    for r in rows:
        if abs(r.get("bias_se", 0.0)) > BIAS_SE_WARN:  # (nan compares False)
            print(f"nsmass grid: WARNING: theta_E {r['theta_e']:g}\" lens ({r['lens_x']:g}, {r['lens_y']:g}) px, PSF "
                  f"{r['psf']}: the fits are biased by {r['bias_se']:+.1f} standard errors (> {BIAS_SE_WARN:g}): "
                  "its sigma/theta is not the error on theta_E", file=sys.stderr)
        print(f"theta_E {r['theta_e']:g}\" lens ({r['lens_x']:g}, {r['lens_y']:g}) px, PSF {r['psf']}, "
              f"{r['photons']:.3g} photons, beta {r['beta']:g}\" n_max {r['nmax']}: sigma/theta = {100 * r['sigma_rel']:.2f} %, bias {100 * r['bias_rel']:+.2f} %"
              f" (n = {r['n']})")
    print(f"wrote {store.out / 'summary.csv'}, " + ", ".join(str(m) for m in maps))


def add_parsers(sub, fmt):
    s = sub.add_parser("grid", help="forecast grid of campaign configurations on Dask (Parquet results, a map)",
                       formatter_class=fmt)
    s.add_argument("spec", help="grid specification (TOML: [grid] axes theta_e [arcsec], lens_pix [pixels], psf, "
                                "photons, sky_ratio, beta [arcsec], nmax; [image]; realizations, seed, chunk; see "
                                "nsmass.forecast.spec)")
    s.add_argument("--out", required=True, help="results folder (rerun to resume; another grid's folder is refused)")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--scheduler", default=None,
                   help="address of a running Dask scheduler (tcp://host:8786), used unchanged (default: start a "
                        "local cluster)")
    g.add_argument("--serial", action="store_true", help="no Dask: run every task in this process")
    s.add_argument("--workers", type=positive_int, default=None,
                   help="worker processes of the local cluster (default: one per core)")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_grid)
