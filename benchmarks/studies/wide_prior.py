"""Study: the evidence's source model with its prior widened, on real-galaxy study images.

    .venv/bin/python benchmarks/studies/wide_prior.py RUN_JSON SEED LO HI PARTS.jsonl   # fit images LO..HI-1
    .venv/bin/python benchmarks/studies/wide_prior.py --render PARTS.jsonl [...]         # write the table

Each image of a ``nsmass reproduce realgal`` run (its ``realgal.json``: the truth and the
evidence's choice of beta, n_max, amplitude and decay) is redrawn from its seed and refitted
as the study fits it (dense path, best fit on a 12-point grid, Delta(-2 ln L) = 1 errors) with
the order-law prior's widths multiplied by W = 10 and 100: the basis the evidence chose, a
prior that lets the data decide the structure near the lens.  ``--render`` writes
``docs/reproduction/wide_prior.{json,md}``: per W, the mean and rms pull and the 68/95 %
coverage of the statistical errors (no systematic floor), beside the evidence's own prior
(W = 1, from the run).
"""

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
WIDTHS = (10.0, 100.0)


def refit(run_json, seed, lo, hi, out):
    import jax

    jax.config.update("jax_enable_x64", True)
    from nsmass.inference.fit import LensLikelihood
    from nsmass.model.shapelets import ShapeletBasis
    from nsmass.model.source_prior import OrderPrior
    from nsmass.studies import realgal as R

    rows = json.loads(Path(run_json).read_text())["rows"]
    with open(out, "a") as fh:
        for r in rows:
            i = r["index"]
            if not lo <= i < hi:
                continue
            data, truth = R.draw_image(i, seed, ROOT.parent / "shared" / "data" / "galaxies")
            assert abs(truth["theta_e"] - r["truth"]["theta_e"]) < 1e-15, "the run's images are not these"
            ch = r["fits"]["auto"]["chosen"]
            b = ShapeletBasis(ch["beta"], ch["nmax"], "triangular")
            sig = OrderPrior(ch["amplitude"], ch["decay"]).sigma(b)
            res = {"index": i, "seed": seed, "truth": truth["theta_e"]}
            for w in WIDTHS:
                t0 = time.time()
                lk = LensLikelihood(data, b, truth["lens_pix"], theta_e_max=1.5 * 0.012, prior_sigma=w * sig,
                                    method="direct", lens_light="point" if truth["lens_flux"] else None)
                fit = lk.best_fit(0.002, 0.018, n_grid=12)
                res[f"W{w:g}"] = {"theta_e": fit.theta_e, "err_minus": fit.err_minus, "err_plus": fit.err_plus,
                                  "sigma": fit.sigma_laplace, "reduced_chi2": fit.reduced_chi2,
                                  "wall_s": time.time() - t0}
            fh.write(json.dumps(res) + "\n")
            fh.flush()


def summary(rows, runs):
    from nsmass.inference.rules import at_bracket_edge
    from nsmass.inference.systematics import coverage

    out = {}
    for key in ["W1"] + [f"W{w:g}" for w in WIDTHS]:
        t, th, em, ep, s = [], [], [], [], []
        for r in rows:
            f = runs[(r["seed"], r["index"])]["fits"]["auto"] if key == "W1" else r[key]
            t.append(r["truth"])
            th.append(f["theta_e"])
            em.append(f["err_minus"])
            ep.append(f["err_plus"])
            s.append(f["sigma"])
        t, th, em, ep, s = map(lambda v: np.asarray(v, float), (t, th, em, ep, s))
        edge = at_bracket_edge(th, 0.002, 0.018)  # the study's search range: such a fit counts as not covered
        ok = ~edge & np.isfinite(s)
        pull = (th[ok] - t[ok]) / s[ok]
        em, ep = np.where(ok, em, 0.0), np.where(ok, ep, 0.0)
        out[key] = {"n": int(t.size), "at_edge": int(np.sum(~ok)), "mean_pull": float(pull.mean()),
                    "rms_pull": float(np.sqrt(np.mean(pull**2))),
                    "coverage68": coverage(t, th, em, ep, 1.0), "coverage95": coverage(t, th, em, ep, 1.96),
                    "median_sigma_rel": float(np.median(s[ok] / t[ok]))}
    return out


def markdown(summ, seeds):
    lines = ["# The evidence's source model with a wider prior", "",
             "Written by `benchmarks/studies/wide_prior.py` (do not edit by hand). Images of `nsmass reproduce "
             f"realgal` (seeds {', '.join(map(str, seeds))}) refitted with the basis the evidence chose and its "
             "order-law prior's widths times W; statistical errors only (no systematic floor). A fit on the edge "
             "of the searched range (0.002-0.018\") is left out of the pulls and counted as not covered.", "",
             "| prior | images | at the range's edge | mean pull | rms pull | 68 % coverage | 95 % coverage | "
             "median sigma / theta_E |",
             "|---|---|---|---|---|---|---|---|"]
    for key, v in summ.items():
        name = "the evidence's (W = 1)" if key == "W1" else f"W = {key[1:]}"
        lines.append(f"| {name} | {v['n']} | {v['at_edge']} | {v['mean_pull']:+.2f} | {v['rms_pull']:.2f} | "
                     f"{v['coverage68']:.0%} | "
                     f"{v['coverage95']:.0%} | {100 * v['median_sigma_rel']:.2f} % |")
    return "\n".join(lines) + "\n"


def render(parts):
    rows = [json.loads(s) for p in parts for s in Path(p).read_text().splitlines() if s.strip()]
    seeds = sorted({r["seed"] for r in rows})
    runs = {}
    for folder in (ROOT / "docs" / "reproduction").glob("**/realgal.json"):
        j = json.loads(folder.read_text())
        for r in j["rows"]:
            runs[(j["seed"], r["index"])] = r
    summ = summary(rows, runs)
    out = ROOT / "docs" / "reproduction"
    (out / "wide_prior.json").write_text(json.dumps({"seeds": seeds, "summary": summ, "rows": rows}, indent=1) + "\n")
    text = markdown(summ, seeds)
    (out / "wide_prior.md").write_text(text)
    print(text)


if __name__ == "__main__":
    if sys.argv[1] == "--render":
        render(sys.argv[2:])
    else:
        refit(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5])
