"""Speed and accuracy of the marginal likelihood and of the Table 1 campaign.

Run (lenstronomy is in environment.lock):

    .venv/bin/python benchmarks/bench_likelihood.py [--quick] [--out benchmarks/results/likelihood.json]

Reports, in one run and on one machine:
1. time per -2 ln L evaluation, paper set-up (71x71, beta=0.03", square n_max=21):
   nsmass fast expansion, nsmass dense direct path, lenstronomy 1.14 (SHAPELETS n_max=21
   triangular, POINT_MASS, ImageLinearFit source_marg=True); ratios; |Delta(-2lnL)| of
   the fast path against the direct path; lenstronomy vs nsmass triangular (constant offset);
2. Table 1 campaign per realisation, fast vs direct, both with the same scalar
   optimiser, with the paper's data-dependent variance and with a fixed variance map;
3. the largest array of each path.
Targets (README): fast >= 5x lenstronomy tri-21 and >= 5x direct with |Delta| <= 0.01;
campaign >= 5x (data variance) and >= 20x (fixed variance).
"""

import argparse
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from nsmass.observation.exposure import ImageData  # noqa: E402
from nsmass.inference.fit import LensLikelihood  # noqa: E402
from nsmass.inference.montecarlo import CampaignSpec, _make_batch_fn  # noqa: E402
from nsmass.model.shapelets import ShapeletBasis  # noqa: E402
from nsmass.model.simulate import SimulationConfig, simulate  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))


def best_time(fn, repeat, warm=2):
    for _ in range(warm):
        fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), float(np.min(ts))


def machine():
    import os

    cpu = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "jax": jax.__version__,
            "backend": jax.default_backend()}


def bench_eval(repeat):
    cfg = SimulationConfig(theta_e=0.005, lens_pix=(2.5, -2.5))
    data = ImageData.from_observation(simulate(cfg, 1))
    sq = ShapeletBasis(0.03, 21, "square")
    tri = ShapeletBasis(0.03, 21, "triangular")
    te = 0.005
    res = {}
    fast = LensLikelihood(data, sq, cfg.lens_pix, method="fast", theta_e_max=0.01)
    direct = LensLikelihood(data, sq, cfg.lens_pix, method="direct")
    fast_tri = LensLikelihood(data, tri, cfg.lens_pix, method="fast", theta_e_max=0.01)
    direct_tri = LensLikelihood(data, tri, cfg.lens_pix, method="direct")
    for name, lk in [("nsmass_fast_square21", fast), ("nsmass_direct_square21", direct),
                     ("nsmass_fast_tri21", fast_tri), ("nsmass_direct_tri21", direct_tri)]:
        f = lk.neg2lnl_fn
        med, mn = best_time(lambda: f(te).block_until_ready(), repeat)
        res[name] = {"median_s": med, "min_s": mn}
    t0 = time.perf_counter()
    LensLikelihood(data, sq, cfg.lens_pix, method="fast", theta_e_max=0.0100001)
    res["nsmass_fast_square21_setup_s"] = time.perf_counter() - t0  # includes compilation
    ts = np.linspace(0.001, 0.01, 10)
    diff = np.abs(fast.scan(ts)[0] - direct.scan(ts)[0])
    res["fast_vs_direct_max_abs_delta"] = float(diff.max())
    res["fast_near_pixels"] = int(len(fast.near_idx))
    try:
        from _lenstronomy_ref import lenstronomy_loglike_factory

        import lenstronomy

        ll = lenstronomy_loglike_factory(data.image, np.sqrt(data.variance), cfg.grid.pixscale, 21, 0.03,
                                         cfg.lens_arcsec)
        med, mn = best_time(lambda: ll(te), max(3, repeat // 4), warm=1)
        res["lenstronomy_tri21"] = {"median_s": med, "min_s": mn, "version": lenstronomy.__version__}
        offs = np.array([-2 * ll(t) - float(direct_tri.evaluate(t).neg2lnl) for t in (0.002, 0.005, 0.008)])
        res["lenstronomy_minus_nsmass_tri21_offset"] = float(offs.mean())
        res["lenstronomy_offset_spread"] = float(offs.max() - offs.min())
    except ImportError as exc:
        res["lenstronomy_tri21"] = {"skipped": f"lenstronomy not installed ({exc})"}
    res["largest_array_bytes"] = {
        "direct_design_matrix": 71 * 71 * sq.size * 8,
        "fast_H_series": (fast.order + 1) * sq.size**2 * 8,
    }
    return res


def bench_campaign(n_fast, n_direct):
    out = {}
    for variance in ("data", "model"):
        row = {}
        for method, n in (("fast", n_fast), ("direct", n_direct)):
            spec = CampaignSpec(sim=SimulationConfig(theta_e=0.005, lens_pix=(2.5, -2.5)),
                                basis=ShapeletBasis(0.03, 21), bracket=(0.0025, 0.0075), variance=variance,
                                method=method, seed=123)
            t0 = time.perf_counter()
            fn = _make_batch_fn(spec)  # builds tables/series, compiles on first call
            keys = jax.numpy.stack([jax.random.fold_in(jax.random.PRNGKey(99), i) for i in range(8)])
            jax.block_until_ready(fn(keys))
            setup = time.perf_counter() - t0
            reps = max(1, n // 8)
            t0 = time.perf_counter()
            for r in range(reps):
                keys = jax.numpy.stack([jax.random.fold_in(jax.random.PRNGKey(r), i) for i in range(8)])
                jax.block_until_ready(fn(keys))
            per = (time.perf_counter() - t0) / (8 * reps)
            row[method] = {"per_realisation_s": per, "setup_s": setup, "realisations_timed": 8 * reps}
        row["speedup"] = row["direct"]["per_realisation_s"] / row["fast"]["per_realisation_s"]
        out[variance] = row
    out["fixed_variance_tables_bytes"] = CampaignSpec().grid_points * ShapeletBasis(0.03, 21).size ** 2 * 8
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer repeats")
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "likelihood.json"))
    a = p.parse_args()
    repeat = 8 if a.quick else 30
    res = {"machine": machine(), "eval": bench_eval(repeat),
           "campaign": bench_campaign(16 if a.quick else 48, 8 if a.quick else 16)}
    e, c = res["eval"], res["campaign"]
    fast = e["nsmass_fast_square21"]["median_s"]
    lines = [
        f"machine: {res['machine']['cpu']} ({res['machine']['cores']} cores), jax {res['machine']['jax']}",
        "| path | ms per -2lnL | vs nsmass fast |", "|---|---|---|",
    ]
    for k in ("nsmass_fast_square21", "nsmass_direct_square21", "nsmass_fast_tri21", "nsmass_direct_tri21",
              "lenstronomy_tri21"):
        if "median_s" in e.get(k, {}):
            lines.append(f"| {k} | {e[k]['median_s'] * 1e3:.2f} | {e[k]['median_s'] / fast:.1f}x |")
    lines.append(f"max |Delta(-2lnL)| fast vs direct over theta_E in [0.001, 0.01]: {e['fast_vs_direct_max_abs_delta']:.2e}")
    if "lenstronomy_minus_nsmass_tri21_offset" in e:
        lines.append(f"lenstronomy - nsmass (tri-21, -2lnL): constant {e['lenstronomy_minus_nsmass_tri21_offset']:.6f}, "
                     f"spread over theta_E {e['lenstronomy_offset_spread']:.1e}")
    for v in ("data", "model"):
        r = c[v]
        lines.append(f"campaign ({v} variance): fast {r['fast']['per_realisation_s'] * 1e3:.1f} ms, direct "
                     f"{r['direct']['per_realisation_s'] * 1e3:.1f} ms per realisation -> {r['speedup']:.1f}x")
    write_report(res, lines, a.out)


def write_report(res, lines, out):
    """Store the results with their human-readable report in ``out`` (JSON), the tables beside
    it (``likelihood.md``, :func:`markdown`), and print it."""
    from _results import write_results

    res["report"] = lines
    write_results(out, res, markdown)


EVAL_ROWS = (("nsmass fast expansion, square n_max = 21 (484 coefficients)", "nsmass_fast_square21"),
             ("nsmass dense direct path, square n_max = 21", "nsmass_direct_square21"),
             ("lenstronomy, SHAPELETS n_max = 21 triangular (253), POINT_MASS, `ImageLinearFit`, `source_marg=True`",
              "lenstronomy_tri21"),
             ("nsmass fast expansion, triangular n_max = 21 (same basis as lenstronomy)", "nsmass_fast_tri21"),
             ("nsmass dense direct path, triangular n_max = 21", "nsmass_direct_tri21"))


def markdown(res):
    """``likelihood.md``: the tables of one run's ``likelihood.json``."""
    m, e, c = res["machine"], res["eval"], res["campaign"]
    fast = e["nsmass_fast_square21"]["median_s"]
    lt = e.get("lenstronomy_tri21", {})
    md = ["# The marginal likelihood: time per evaluation and the Table 1 campaign", "",
          f"Written by `benchmarks/bench_likelihood.py` (do not edit by hand) from `likelihood.json`: {m['cpu']}, "
          f"{m['cores']} cores, jax {m['jax']}, {m['backend']}, float64. Paper set-up: 71 x 71 pixels, beta = 0.03\", "
          "theta_E = 0.005\", no PSF. Median of the timed repeats.", "",
          "| path | ms per -2 ln L | vs nsmass fast (square) |", "|---|---|---|"]
    for name, key in EVAL_ROWS:
        if "median_s" in e.get(key, {}):
            label = name.replace("lenstronomy,", f"lenstronomy {lt.get('version', '')},") if key == "lenstronomy_tri21" else name
            md.append(f"| {label} | {1e3 * e[key]['median_s']:.1f} | {e[key]['median_s'] / fast:.1f}x |")
    md += ["", f"- Accuracy: max |Delta(-2 ln L)| of the fast path against the direct path over theta_E in "
           f"[0.001, 0.01]\" = {e['fast_vs_direct_max_abs_delta']:.1e} (target <= 0.01)."]
    if "lenstronomy_minus_nsmass_tri21_offset" in e:
        md.append(f"- Cross-code: lenstronomy's -2 ln L minus nsmass's (triangular basis) is the constant "
                  f"{e['lenstronomy_minus_nsmass_tri21_offset']:.6f} (the shapelet normalisation) to "
                  f"{e['lenstronomy_offset_spread']:.0e} over theta_E.")
    b = e["largest_array_bytes"]
    md += [f"- Largest arrays: the dense design matrix {b['direct_design_matrix'] / 1e6:.1f} MB (direct path); the "
           f"far-field series {b['fast_H_series'] / 1e6:.1f} MB (fast path); the fixed-variance tables "
           f"{c['fixed_variance_tables_bytes'] / 1e6:.0f} MB (campaigns with a fixed variance map).", "",
           "Table 1 campaign (theta_E = 0.005\", lens (2.5, -2.5)), per realisation, the same scalar optimiser on "
           "both paths:", "",
           "| variance | fast [ms] | direct [ms] | speed-up (target) | realisations timed (fast / direct) |",
           "|---|---|---|---|---|"]
    for key, name, target in (("data", "data-dependent, sigma^2 = raw counts (the paper)", 5),
                              ("model", "fixed variance map", 20)):
        r = c[key]
        md.append(f"| {name} | {1e3 * r['fast']['per_realisation_s']:.1f} | {1e3 * r['direct']['per_realisation_s']:.0f} "
                  f"| {r['speedup']:.1f}x (>= {target}x) | {r['fast']['realisations_timed']} / "
                  f"{r['direct']['realisations_timed']} |")
    return "\n".join(md) + "\n"


if __name__ == "__main__":
    main()
