"""Speed of the PSF-aware likelihood: the paper set-up through a 30-m J-band Airy PSF.

Run (lenstronomy is in environment.lock):

    .venv/bin/python benchmarks/bench_psf.py [--quick] [--out benchmarks/results/psf.json]

(also writes the table ``psf.md`` beside the JSON: docs/telescope.md links it).

Reports, in one run on one machine (71x71 pixels of 4 mas, beta = 0.03", shapelets
n_max = 21; the PSF is the 30 m, 1.25 um Airy pattern sampled at 2 mas, the sky at 2x2
sub-pixels of a field padded by the kernel's radius):
1. time per -2 ln L: nsmass convolved fast series, nsmass PSF-aware direct path (both
   square and triangular n_max = 21) and lenstronomy 1.14 (SHAPELETS n_max = 21, i.e.
   triangular, POINT_MASS, PSF('PIXEL') with the same kernel, supersampled convolution of
   the whole kernel at 2x2, ImageLinearFit source_marg=True, grid padded under the
   likelihood mask); |Delta(-2 ln L)| fast vs direct and lenstronomy vs nsmass direct;
2. the fast path's one-off build per image (series through the PSF);
3. what a user sees: a 100-point theta_E scan on one image in this (warm) process, with
   nsmass's build included, against lenstronomy's 100 evaluations.
Targets (issue 8): fast >= 5x lenstronomy and >= 5x the direct path, |Delta| <= 0.01.
"""

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from nsmass.observation.exposure import ImageData  # noqa: E402
from nsmass.inference.fit import LensLikelihood  # noqa: E402
from nsmass.model.instrument import Instrument  # noqa: E402
from nsmass.model.psf import PSF  # noqa: E402
from nsmass.model.shapelets import ShapeletBasis  # noqa: E402
from nsmass.model.simulate import SimulationConfig, mean_counts, simulate  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from bench_likelihood import best_time, machine, write_report  # noqa: E402


def airy(scale):
    return PSF.airy(30.0, 1.25, scale)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="fewer repeats")
    p.add_argument("--out", default=str(Path(__file__).parent / "results" / "psf.json"))
    a = p.parse_args()
    repeat = 5 if a.quick else 15
    cfg = SimulationConfig(theta_e=0.008, lens_pix=(2.5, -2.5), supersample=5)
    data = ImageData.from_observation(simulate(cfg, 1, mu=mean_counts(cfg, psf=airy)))
    psf = airy(cfg.grid.pixscale / 2)
    inst = Instrument(cfg.grid, psf)
    te, hi = 0.008, 0.012
    res = {"machine": machine(), "setup": {"psf": psf.name, "psf_scale": psf.scale, "kernel": psf.size,
                                           "supersample": inst.supersample, "pad_pixels": inst.pad,
                                           "theta_e": te, "theta_e_max": hi}}
    ev = {}
    lks = {}
    for kind in ("square", "triangular"):
        b = ShapeletBasis(0.03, 21, kind)
        t0 = time.perf_counter()
        fast = LensLikelihood(data, b, cfg.lens_pix, instrument=inst, theta_e_max=hi)
        jax.block_until_ready(fast._args[0].H)
        ev[f"fast_{kind}_first_build_s"] = time.perf_counter() - t0  # includes compilation
        t0 = time.perf_counter()
        fast = LensLikelihood(data, b, cfg.lens_pix, instrument=inst, theta_e_max=hi * (1 + 1e-9))
        jax.block_until_ready(fast._args[0].H)
        ev[f"fast_{kind}_build_s"] = time.perf_counter() - t0
        direct = LensLikelihood(data, b, cfg.lens_pix, method="direct", instrument=inst)
        for name, lk in ((f"nsmass_fast_{kind}21", fast), (f"nsmass_direct_{kind}21", direct)):
            med, mn = best_time(lambda: lk.neg2lnl_fn(te).block_until_ready(), repeat)
            ev[name] = {"median_s": med, "min_s": mn}
        ts = np.linspace(0.002, hi, 6)
        ev[f"fast_vs_direct_{kind}_max_abs_delta"] = float(np.abs(fast.scan(ts)[0] - direct.scan(ts)[0]).max())
        lks[kind] = (fast, direct)
    from _lenstronomy_ref import lenstronomy_loglike_factory

    import lenstronomy

    ll = lenstronomy_loglike_factory(data.image, np.sqrt(data.variance), cfg.grid.pixscale, 21, 0.03,
                                     cfg.lens_arcsec, psf_kernel=psf.kernel, supersampling=2, pad=inst.pad)
    med, mn = best_time(lambda: ll(te), max(3, repeat // 3), warm=1)
    ev["lenstronomy_tri21"] = {"median_s": med, "min_s": mn, "version": lenstronomy.__version__}
    direct_tri = lks["triangular"][1]
    offs = np.array([-2 * ll(t) - float(direct_tri.evaluate(t).neg2lnl) for t in (0.004, 0.008, 0.012)])
    ev["lenstronomy_minus_nsmass_direct_tri21_spread"] = float(np.ptp(offs))
    res["eval"] = ev
    # a user's 100-point scan on one image (warm process): nsmass build + scan vs lenstronomy
    b = ShapeletBasis(0.03, 21, "triangular")
    ts = np.linspace(0.004, hi, 100)
    t0 = time.perf_counter()
    lk = LensLikelihood(data, b, cfg.lens_pix, instrument=inst, theta_e_max=hi * (1 + 2e-9))
    lk.scan(ts)
    scan_ns = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_ls = 20 if a.quick else 100
    for t in ts[:n_ls]:
        ll(t)
    scan_ls = (time.perf_counter() - t0) * 100 / n_ls
    res["scan100"] = {"nsmass_fast_tri21_s": scan_ns, "lenstronomy_tri21_s": scan_ls,
                      "lenstronomy_points_timed": n_ls}
    f = ev["nsmass_fast_triangular21"]["median_s"]
    lines = [f"machine: {res['machine']['cpu']} ({res['machine']['cores']} cores), jax {res['machine']['jax']}",
             f"PSF {psf.name}, {psf.size}x{psf.size} at {psf.scale}\", sky on {inst.supersample}x{inst.supersample} "
             f"sub-pixels, field padded by {inst.pad} pixels",
             "| path | ms per -2lnL | vs nsmass fast (tri-21) |", "|---|---|---|"]
    for k in ("nsmass_fast_square21", "nsmass_direct_square21", "nsmass_fast_triangular21",
              "nsmass_direct_triangular21", "lenstronomy_tri21"):
        lines.append(f"| {k} | {ev[k]['median_s'] * 1e3:.1f} | {ev[k]['median_s'] / f:.1f}x |")
    lines += [f"fast build per image: square {ev['fast_square_build_s']:.2f} s, triangular "
              f"{ev['fast_triangular_build_s']:.2f} s (first, with compilation: {ev['fast_square_first_build_s']:.1f} s, "
              f"{ev['fast_triangular_first_build_s']:.1f} s)",
              f"max |Delta(-2lnL)| fast vs direct: square {ev['fast_vs_direct_square_max_abs_delta']:.1e}, "
              f"triangular {ev['fast_vs_direct_triangular_max_abs_delta']:.1e}; lenstronomy vs nsmass direct "
              f"(theta_E dependence): {ev['lenstronomy_minus_nsmass_direct_tri21_spread']:.1e}",
              f"100-point scan, warm process: nsmass {scan_ns:.1f} s (build included), lenstronomy "
              f"{scan_ls:.1f} s -> {scan_ls / scan_ns:.1f}x"]
    write_report(res, lines, a.out)
    Path(a.out).with_suffix(".md").write_text(markdown(res))


ROWS = (("nsmass fast, triangular (253 shapelets)", "nsmass_fast_triangular21"),
        ("nsmass direct, triangular", "nsmass_direct_triangular21"),
        ("lenstronomy 1.14 (`SHAPELETS`, `POINT_MASS`, `PSF('PIXEL')`, same kernel)", "lenstronomy_tri21"),
        ("nsmass fast, square (484)", "nsmass_fast_square21"), ("nsmass direct, square", "nsmass_direct_square21"))


def markdown(res):
    """``psf.md``: the table of one run's ``psf.json``."""
    ev, st, sc = res["eval"], res["setup"], res["scan100"]
    f = ev["nsmass_fast_triangular21"]["median_s"]
    lines = ["# The likelihood through a 30-m J-band PSF: time per evaluation", "",
             f"Written by `benchmarks/bench_psf.py` (do not edit by hand) from `psf.json`: {res['machine']['cpu']}, "
             f"{res['machine']['cores']} cores, jax {res['machine']['jax']}; the paper set-up (71 x 71 pixels, beta "
             f"0.03\", n_max 21) through {st['psf']} sampled at {1e3 * st['psf_scale']:g} mas, the sky on "
             f"{st['supersample']} x {st['supersample']} sub-pixels of a field padded by {st['pad_pixels']} pixels.", "",
             "| path (n_max = 21) | ms per -2 ln L | vs nsmass fast (triangular) |", "|---|---|---|"]
    for name, key in ROWS:
        lines.append(f"| {name} | {1e3 * ev[key]['median_s']:.1f} | {ev[key]['median_s'] / f:.1f}x |")
    lines += ["", f"|Delta(-2 ln L)| fast vs direct: {ev['fast_vs_direct_triangular_max_abs_delta']:.1e} (triangular), "
              f"{ev['fast_vs_direct_square_max_abs_delta']:.1e} (square); lenstronomy vs nsmass direct, theta_E "
              f"dependence: {ev['lenstronomy_minus_nsmass_direct_tri21_spread']:.1e}. The fast path's build per image: "
              f"{ev['fast_triangular_build_s']:.2f} s (triangular) / {ev['fast_square_build_s']:.2f} s (square), "
              f"{ev['fast_triangular_first_build_s']:.1f} s / {ev['fast_square_first_build_s']:.1f} s for the first of "
              f"a geometry (compilation included). A 100-point theta_E scan in a warm process: nsmass "
              f"{sc['nsmass_fast_tri21_s']:.1f} s (build included), lenstronomy {sc['lenstronomy_tri21_s']:.1f} s "
              f"({sc['lenstronomy_tri21_s'] / sc['nsmass_fast_tri21_s']:.1f}x)."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
