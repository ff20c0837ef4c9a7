"""Study: the evidence's shapelets plus a local GP patch about the lens, on real-galaxy study images.

    .venv/bin/python benchmarks/studies/local_patch.py RUN_JSON LO HI PARTS.jsonl   # fit images LO..HI-1
    .venv/bin/python benchmarks/studies/local_patch.py RUN_JSON LO HI PARTS.jsonl marginal   # sigma integrated
    .venv/bin/python benchmarks/studies/local_patch.py RUN_JSON LO HI PARTS.jsonl radius=12  # a wider patch
    .venv/bin/python benchmarks/studies/local_patch.py --render PARTS.jsonl [...]   # write the table

Each image of a ``nsmass reproduce realgal`` run (its ``realgal.json``: seed, source sets,
the truth and the evidence's choice of beta, n_max, amplitude and decay) is redrawn from its
seed (rendered by lenstronomy) and refitted with :func:`nsmass.inference.local_source.fit_with_patch`:
the basis and order-law prior the evidence chose, plus a patch of cubic B-splines on
one-pixel nodes within 8 pixels of the lens with a Matérn-3/2 GP prior whose amplitude and
length maximise the evidence (the amplitude profiled at every theta_E; with ``marginal``,
integrated under a log-uniform prior).  ``--render`` writes
``docs/reproduction/local_patch.{json,md}``: per source set, the evidence's shapelets alone
(from the run, statistical errors) beside shapelets + patch: the fits on the edge of the
searched range, mean and rms pull, 68/95 % coverage, how often the evidence wanted the
patch (gain in -2 ln Z > 10), the wall time.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
from nsmass.studies.realgal import THETA_RANGE as RANGE  # the study's theta_E search range
GAIN = 10.0  # -2 ln Z gain that counts as "the data want the patch" (a Bayes factor of e^5)


def refit(run_json, lo, hi, out, amplitude="profile", radius=None):
    import jax

    jax.config.update("jax_enable_x64", True)
    from nsmass.inference.local_source import fit_with_patch
    from nsmass.model.shapelets import ShapeletBasis
    from nsmass.model.source_prior import OrderPrior
    from nsmass.studies import realgal as R

    run = json.loads(Path(run_json).read_text())
    seed, sources = run["seed"], tuple(run.get("sources", ("aegis",)))
    done = set()
    if Path(out).exists():
        done = {(r["seed"], r["index"]) for r in map(json.loads, Path(out).read_text().splitlines()) if r}
    with open(out, "a") as fh:
        for r in run["rows"]:
            i = r["index"]
            if not lo <= i < hi or (seed, i) in done:
                continue
            data, truth = R.draw_image(i, seed, ROOT.parent / "shared" / "data" / "galaxies", sources=sources)
            assert abs(truth["theta_e"] - r["truth"]["theta_e"]) < 1e-15, "the run's images are not these"
            a = r["fits"]["auto"]
            ch = a["chosen"]
            t0 = time.time()
            f = fit_with_patch(data, truth["lens_pix"], ShapeletBasis(ch["beta"], ch["nmax"], "triangular"),
                               OrderPrior(ch["amplitude"], ch["decay"]), a["theta_e"], RANGE,
                               lens_light="point" if truth["lens_flux"] else None, amplitude=amplitude,
                               **({} if radius is None else {"radius_pix": radius}))
            key = ("patch" if amplitude == "profile" else "patch_marginal") + ("" if radius is None else f"_r{radius:g}")
            res = {"index": i, "seed": seed, "galaxy": truth["galaxy"], "truth": truth["theta_e"], "shapelets": a,
                   key: {**f.to_dict(), "wall_s": time.time() - t0}}
            fh.write(json.dumps(res) + "\n")
            fh.flush()
            print(f"seed {seed} image {i}: truth {truth['theta_e']:.5f} shapelets {a['theta_e']:.5f} patch "
                  f"{f.theta_e:.5f} [{f.interval68[0]:.5f}, {f.interval68[1]:.5f}] gain {f.evidence_gain:.1f}",
                  flush=True)


def summary(rows, runs):
    from nsmass.inference.rules import at_bracket_edge

    out = {}
    extra = sorted({k for r in rows for k in r if k.startswith("patch_")})
    keys = ["shapelets", "patch"] + [k for k in extra if all(k in r for r in rows)]
    for key in keys:
        t, th, lo68, hi68, lo95, hi95, s, wall = ([] for _ in range(8))
        for r in rows:
            tt = r["truth"]
            if key == "shapelets":  # the fit the patch started from: kept in the row (the runs' may be refitted since)
                f = r["shapelets"] if "shapelets" in r else runs[(r["seed"], r["index"])]["fits"]["auto"]
                em, ep = f["err_minus"], f["err_plus"]
                i68 = (f["theta_e"] - em, f["theta_e"] + ep)
                i95 = (f["theta_e"] - 1.96 * em, f["theta_e"] + 1.96 * ep)
                sig = f["sigma"]
            else:
                f = r[key]
                i68, i95 = f["interval68"], f["interval95"]
                sig = 0.5 * (i68[1] - i68[0])
            t.append(tt)
            th.append(f["theta_e"])
            lo68.append(i68[0]), hi68.append(i68[1]), lo95.append(i95[0]), hi95.append(i95[1])
            s.append(sig)
            wall.append(f["wall_s"])
        t, th, lo68, hi68, lo95, hi95, s = map(lambda v: np.asarray(v, float), (t, th, lo68, hi68, lo95, hi95, s))
        edge = at_bracket_edge(th, *RANGE)  # a fit on the range's edge counts as not covered
        ok = ~edge
        pull = (th[ok] - t[ok]) / s[ok]
        v = {"n": int(t.size), "at_edge": int(np.sum(edge)), "mean_pull": float(pull.mean()),
             "rms_pull": float(np.sqrt(np.mean(pull**2))),
             "coverage68": float(np.mean(ok & (lo68 <= t) & (t <= hi68))),
             "coverage95": float(np.mean(ok & (lo95 <= t) & (t <= hi95))),
             "median_sigma_rel": float(np.median(s[ok] / t[ok])), "mean_wall_s": float(np.mean(wall))}
        if key != "shapelets":
            gains = np.array([r[key]["evidence_gain"] for r in rows])
            v["patch_wanted"] = int(np.sum(gains > GAIN))
            v["median_gain"] = float(np.median(gains))
        out[key] = v
    return out


def markdown(by_set):
    lines = ["# Shapelets plus a local GP patch about the lens", "",
             "Written by `benchmarks/studies/local_patch.py` (do not edit by hand). Images of `nsmass reproduce "
             "realgal` (rendered by lenstronomy) refitted with the evidence's shapelet basis and prior plus a patch of "
             "cubic B-splines on one-pixel nodes within 8 pixels of the lens, Matérn-3/2 GP prior, amplitude and length "
             "by the evidence (`nsmass.inference.local_source`). Statistical intervals only (no systematic floor): "
             "the shapelets' from their Delta(-2 ln L) errors, the patch's the 16-84 / 2.5-97.5 % points of theta_E's "
             "posterior. A fit on the edge of the searched range (0.002-0.018\") counts as not covered and is left "
             f"out of the pulls. \"Patch wanted\": its evidence gain in -2 ln Z exceeds {GAIN:g} (at the mode). "
             "Wall per image: the shapelets' whole fit (the evidence's search included, from the run); the patch's "
             "refit alone, on top of it. \"sigma marginalised\": the patch amplitude integrated under a log-uniform "
             "prior over 1e-5-1 x the peak pixel instead of profiled.", "",
             "| galaxies (seeds) | source model | images | at the range's edge | mean pull | rms pull | 68 % coverage | "
             "95 % coverage | median sigma / theta_E | patch wanted | wall per image |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, (seeds, summ) in by_set.items():
        for key, v in summ.items():
            model = {"shapelets": "evidence's shapelets", "patch": "shapelets + patch (sigma profiled)",
                     "patch_marginal": "shapelets + patch (sigma marginalised)"}.get(key)
            if model is None:  # patch_r12: a wider patch
                model = f"shapelets + patch of radius {key.split('_r')[1]} pixels (sigma profiled)"
            wanted = f"{v['patch_wanted']} of {v['n']}" if "patch_wanted" in v else ""
            lines.append(f"| {name} ({', '.join(map(str, seeds))}) | {model} | {v['n']} | {v['at_edge']} | "
                         f"{v['mean_pull']:+.2f} | {v['rms_pull']:.2f} | {v['coverage68']:.0%} | {v['coverage95']:.0%} | "
                         f"{100 * v['median_sigma_rel']:.2f} % | {wanted} | {v['mean_wall_s']:.0f} s |")
    return "\n".join(lines) + "\n"


def _set(row):
    return "RandomKnots" if row["galaxy"].startswith("GalSim") else "AEGIS"


def render(parts):
    merged = {}  # one row per image: the profiled and the marginalised fits may come from different files
    for p in parts:
        for s in Path(p).read_text().splitlines():
            if s.strip():
                r = json.loads(s)
                merged.setdefault((r["seed"], r["index"]), {}).update(r)
    rows = sorted(merged.values(), key=lambda r: (r["seed"], r["index"]))
    rows = [r for r in rows if "patch" in r]
    runs = {}
    for folder in (ROOT / "docs" / "reproduction").glob("**/realgal.json"):
        j = json.loads(folder.read_text())
        for r in j["rows"]:
            runs[(j["seed"], r["index"])] = r
    by_set = {}
    for name in ("AEGIS", "RandomKnots"):
        sel = [r for r in rows if _set(r) == name]
        if sel:
            by_set[name] = (sorted({r["seed"] for r in sel}), summary(sel, runs))
    out = ROOT / "docs" / "reproduction"
    (out / "local_patch.json").write_text(json.dumps({"summary": {k: {"seeds": s, **v} for k, (s, v) in by_set.items()},
                                                      "rows": rows}, indent=1) + "\n")
    text = markdown(by_set)
    (out / "local_patch.md").write_text(text)
    print(text)


if __name__ == "__main__":
    if sys.argv[1] == "--render":
        render(sys.argv[2:])
    else:
        opts = sys.argv[5:]
        radius = next((float(o.split("=")[1]) for o in opts if o.startswith("radius=")), None)
        refit(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4],
              "marginal" if "marginal" in opts else "profile", radius)
