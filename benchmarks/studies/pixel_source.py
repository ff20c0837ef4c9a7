"""Study: the pixelated source plane against the default shapelets, by the command users run.

    .venv/bin/python benchmarks/studies/pixel_source.py OUT_DIR [N] [SEED] [SOURCES]   # fit images 0..N-1
    .venv/bin/python benchmarks/studies/pixel_source.py --diagnose OUT_DIR INDEX [SEED]  # mesh variants, noise-free
    .venv/bin/python benchmarks/studies/pixel_source.py --render OUT_DIR                # write the tables

Each image is a ``nsmass reproduce realgal`` study image (:func:`nsmass.studies.realgal.draw_image`:
lenstronomy-rendered HST/AEGIS stamps or GalSim RandomKnots through the 30-m AO PSFs, Poisson
noise, lens light on half), written to ``OUT_DIR/images/`` as the FITS a user would have, then
fitted by ``nsmass scan`` itself (its entry point, in process) twice: the default (``--source
auto``, the evidence's shapelets) and ``--source pixels``.  Each row keeps the image's path and
the exact commands (``row["image"]``, ``row["scan_command"]``).  Rows are appended to
``OUT_DIR/pixel_source.jsonl`` as they finish (a rerun skips the done ones).  ``--render`` writes
``docs/reproduction/pixel_source.{json,md}``: per source set and model the mean and rms pull
(statistical errors, no calibration), the 68 / 95 % coverage, the warned fits and the wall time.
``--diagnose`` refits one image's noise-free expectation with mesh variants (traced at the
truth's pilot or not; gradient or curvature; denser near the lens or not) and records theta_E's
pull and -2 ln Z of each: what chose the default mesh.
"""

import contextlib
import io
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
from _results import write_results  # noqa: E402

GRID = (0.002, 0.018, 17)  # the scans' grid [arcsec]: the study's THETA_RANGE, 1 mas steps
MODELS = {"auto": [], "pixels": ["--source", "pixels"]}
UNCALIBRATED = "intervals are statistical: its systematic is not calibrated"  # (every pixel fit's: not counted)
DOC = ROOT / "docs" / "reproduction" / "pixel_source.json"


def _setup():
    import jax

    jax.config.update("jax_enable_x64", True)


def _scan(argv):
    """``nsmass scan ARGV --json`` in process: ``(its JSON, its stderr, wall s)``."""
    from nsmass.cli import main

    out, err = io.StringIO(), io.StringIO()
    t0 = time.time()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["scan", *argv, "--json", "--no-progress"])
    if rc != 0:
        raise RuntimeError(f"nsmass scan {' '.join(argv)} exited {rc}: {err.getvalue()[-2000:]}")
    return json.loads(out.getvalue()), err.getvalue(), time.time() - t0


def run(out_dir, n=24, seed=0, sources=("aegis",)):
    _setup()
    import nsmass
    from nsmass.observation.io import write_fits
    from nsmass.studies.realgal import draw_image

    out_dir = Path(out_dir)
    (out_dir / "images").mkdir(parents=True, exist_ok=True)
    parts = out_dir / "pixel_source.jsonl"
    key = lambda r: (tuple(r["sources"]), r["seed"], r["index"])  # noqa: E731
    done = {key(json.loads(line)) for line in parts.read_text().splitlines()} if parts.exists() else set()
    galaxies = ROOT / "tests" / "data" / "galaxies"
    for i in range(n):
        if (tuple(sources), seed, i) in done:
            continue
        data, truth = draw_image(i, seed, galaxies, sources=tuple(sources))
        img = out_dir / "images" / f"{'-'.join(sources)}_s{seed}_{i:04d}.fits"
        write_fits(img, np.asarray(data.image), np.asarray(data.variance), data.pixscale, psf=data.psf,
                   truth={"TRUE_TE": truth["theta_e"]})
        base = [str(img), "--lens-pix", repr(truth["lens_pix"][0]), repr(truth["lens_pix"][1]),
                "--grid", *(repr(v) for v in GRID[:2]), str(GRID[2])]
        if truth["lens_flux"]:
            base += ["--lens-light", "point"]
        row = {"index": i, "seed": seed, "sources": list(sources), "truth": truth, "image": str(img),
               "nsmass": nsmass.__version__, "commit": _commit(), "fits": {}, "scan_command": {}}
        for model, extra in MODELS.items():
            res, err, wall = _scan(base + extra)
            b = res["best"]
            row["scan_command"][model] = "nsmass scan " + " ".join(base + extra) + " --json"
            row["fits"][model] = {"theta_e": b["theta_e"], "err_minus": b["err_minus"], "err_plus": b["err_plus"],
                                  "interval68": b.get("interval68"), "interval95": b.get("interval95"),
                                  "at_range_end": bool(b["at_grid_edge"]), "reduced_chi2": b["reduced_chi2"],
                                  "misfit_sigma": (res["misfit"] or {}).get("sigma"),
                                  "warnings": res["warnings"], "wall_s": wall, "source": res["source"].get("source"),
                                  "neg2lnz": (res["pixels"] or {}).get("neg2lnz") if model == "pixels"
                                  else res["source"].get("neg2lnz")}
        with parts.open("a") as fh:
            fh.write(json.dumps(row) + "\n")
        f = row["fits"]
        print(f"{i:3d} {truth['galaxy'][:22]:22s} {truth['band']} te={truth['theta_e']:.5f} "
              + " | ".join(f"{m} {_pull(f[m], truth['theta_e']):+.2f} ({f[m]['wall_s']:.0f}s)" for m in MODELS),
              flush=True)


def _commit():
    import subprocess

    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True).stdout.strip() or None


def _sigma(fit):
    """Statistical sigma: half the 68 % interval (the curvature errors' mean for the shapelets)."""
    if fit["err_minus"] is None:
        return float("nan")
    return 0.5 * (fit["err_minus"] + fit["err_plus"])


def _pull(fit, truth):
    return (fit["theta_e"] - truth) / _sigma(fit)


def _covered(fit, truth, which, model):
    """Whether the *statistical* interval holds the truth: the pixels' evidence-posterior interval;
    for the shapelets +-1 / +-1.96 of their errors (their ``best.interval68/95`` are the calibrated)."""
    iv = fit.get(which) if model == "pixels" else None
    if iv is None:
        k = 1.0 if which == "interval68" else 1.959964
        if fit["err_minus"] is None:
            return False
        iv = (fit["theta_e"] - k * fit["err_minus"], fit["theta_e"] + k * fit["err_plus"])
    return bool(iv[0] <= truth <= iv[1])


def summarise(rows):
    out = {}
    for src in sorted({"-".join(r["sources"]) for r in rows}):
        rs = [r for r in rows if "-".join(r["sources"]) == src]
        out[src] = {}
        for m in MODELS:
            fits = [(r["fits"][m], r["truth"]["theta_e"]) for r in rs]
            inside = [(f, t) for f, t in fits if not f["at_range_end"]]
            pulls = np.array([_pull(f, t) for f, t in inside])
            ll = [(f, t) for (f, t), r in zip(fits, rs) if r["truth"]["lens_flux"] and not f["at_range_end"]]
            out[src][m] = {"n": len(fits), "at_range_end": len(fits) - len(inside),
                           "mean_pull": float(pulls.mean()) if len(pulls) else None,
                           "pull_se": float(pulls.std(ddof=1) / math.sqrt(len(pulls))) if len(pulls) > 1 else None,
                           "rms_pull": float(np.sqrt(np.mean(pulls**2))) if len(pulls) else None,
                           "mean_pull_lens_light": float(np.mean([_pull(f, t) for f, t in ll])) if ll else None,
                           "cover68": sum(_covered(f, t, "interval68", m) for f, t in inside),
                           "cover95": sum(_covered(f, t, "interval95", m) for f, t in inside),
                           "warned": sum(bool([w for w in f["warnings"] if UNCALIBRATED not in w]) for f, _ in fits),
                           "wall_s_median": float(np.median([f["wall_s"] for f, _ in fits]))}
    return out


def diagnose(out_dir, index, seed=0):
    """Mesh variants on one image's noise-free expectation (variance - sky)."""
    _setup()
    from nsmass.inference.pixel_source import fit_pixels
    from nsmass.observation.exposure import ImageData
    from nsmass.studies.realgal import SKY, THETA_RANGE, draw_image

    data, truth = draw_image(index, seed, ROOT / "tests" / "data" / "galaxies")
    nf = ImageData(np.asarray(data.variance) - SKY, data.variance, data.pixscale, psf=data.psf)
    ll = "point" if truth["lens_flux"] else None
    variants = {"untraced, curvature (default)": {"regularisation": "curvature"},
                "untraced, gradient": {"regularisation": "gradient"},
                "untraced, curvature, no denser disc near the lens": {"regularisation": "curvature",
                                                                      "near_radius": 0},
                "untraced, curvature, denser disc of 12 pixels": {"regularisation": "curvature", "near_radius": 12},
                "traced at the pilot, curvature": {"regularisation": "curvature", "trace": True},
                "traced at the pilot, gradient": {"regularisation": "gradient", "trace": True}}
    rows = []
    for name, kw in variants.items():
        f = fit_pixels(nf, truth["lens_pix"], THETA_RANGE, lens_light=ll, **kw)
        rows.append({"variant": name, "kwargs": kw, "theta_e": f.theta_e, "sigma": f.sigma,
                     "pull": (f.theta_e - truth["theta_e"]) / f.sigma, "neg2lnz": f.neg2lnz, "vertices": f.mesh.size,
                     "wall_s": f.wall_s})
        print(rows[-1], flush=True)
    path = Path(out_dir) / "pixel_source_diagnose.json"
    path.write_text(json.dumps({"index": index, "seed": seed, "truth": truth, "rows": rows}, indent=2) + "\n")


def markdown(res):
    lines = ["# The pixelated source plane against the default shapelets", "",
             "Written by `benchmarks/studies/pixel_source.py` (do not edit).  Study images of "
             "`nsmass reproduce realgal` (lenstronomy renderings through 30-m AO PSFs, 41 x 41 pixels of 4 mas, "
             f"Poisson noise, lens light on half), each fitted by `nsmass scan` (grid {GRID[0]:g}-{GRID[1]:g}\", "
             f"{GRID[2]} points) with the default source (`auto`: the evidence's shapelets) and with "
             "`--source pixels`.  Pulls and coverage use the *statistical* errors, before any calibration "
             "(the shapelets' `err_minus/err_plus`; the pixels' evidence-posterior 68 % interval); fits at the "
             "range's end are counted apart; 'warned' counts fits with a warning other than the pixels' standing "
             "'not calibrated'.", "",
             f"nsmass {res['nsmass']}; rendered at commit {res['commit']}; rows fitted at "
             f"{', '.join(res['fitted_at']) or 'commits before rows recorded theirs (this session, from 1fd255c)'}; "
             f"{res['n_rows']} images (seeds {', '.join(str(s) for s in res['seeds'])}).", "",
             "| images | model | n | at range end | mean pull (se) | mean pull, lens light | rms pull | 68 % cover | "
             "95 % cover | warned | median wall s |", "|---|---|---|---|---|---|---|---|---|---|---|"]

    def f(v, fmt):
        return "—" if v is None else format(v, fmt)

    for src, models in res["summary"].items():
        for m, s in models.items():
            k = s["n"] - s["at_range_end"]
            lines.append(f"| {src} | {m} | {s['n']} | {s['at_range_end']} | {f(s['mean_pull'], '+.2f')} "
                         f"({f(s['pull_se'], '.2f')}) | {f(s['mean_pull_lens_light'], '+.2f')} | "
                         f"{f(s['rms_pull'], '.2f')} | {s['cover68']}/{k} | {s['cover95']}/{k} | {s['warned']} | "
                         f"{s['wall_s_median']:.0f} |")
    d = res.get("diagnose")
    if d:
        lines += ["", f"## Mesh variants, noise-free (image {d['index']} of seed {d['seed']}: {d['truth']['galaxy']}, "
                  f"{d['truth']['band']}, theta_E {d['truth']['theta_e']:.5f}\")", "",
                  "The image's expectation (no noise) refitted with each variant: a pull here is the method's own "
                  "bias on this galaxy, and -2 ln Z says which the data prefer.", "",
                  "| variant | vertices | theta_E | pull | -2 ln Z |", "|---|---|---|---|---|"]
        for r in d["rows"]:
            lines.append(f"| {r['variant']} | {r['vertices']} | {r['theta_e']:.5f} | {r['pull']:+.2f} | "
                         f"{r['neg2lnz']:.1f} |")
    return "\n".join(lines) + "\n"


def render(out_dir):
    import nsmass

    out_dir = Path(out_dir)
    rows = [json.loads(line) for line in (out_dir / "pixel_source.jsonl").read_text().splitlines()]
    diag = out_dir / "pixel_source_diagnose.json"
    res = {"nsmass": nsmass.__version__, "commit": _commit(), "n_rows": len(rows),
           "fitted_at": sorted({r["commit"] for r in rows if r.get("commit")}),
           "seeds": sorted({r["seed"] for r in rows}), "grid": list(GRID), "summary": summarise(rows),
           "diagnose": json.loads(diag.read_text()) if diag.exists() else None,
           "rows": [{k: r[k] for k in ("index", "seed", "sources", "truth", "fits", "scan_command")} for r in rows]}
    write_results(DOC, res, markdown)


if __name__ == "__main__":
    args = sys.argv[1:]
    if args[:1] == ["--render"]:
        render(args[1])
    elif args[:1] == ["--diagnose"]:
        diagnose(args[1], int(args[2]), int(args[3]) if len(args) > 3 else 0)
    else:
        run(args[0], int(args[1]) if len(args) > 1 else 24, int(args[2]) if len(args) > 2 else 0,
            tuple(args[3].split(",")) if len(args) > 3 else ("aegis",))
