"""Study: how much of the real-galaxy pull is the source model's, and whether any prior
setting removes it (noise-free fits of ``nsmass reproduce realgal`` images).

    .venv/bin/python benchmarks/studies/source_prior_bias.py 13,14,5 [SEED]

For each image of the study (seed 0 unless given), the lenstronomy-rendered image without
its noise (weights from the expected counts + sky) is fitted as ``reproduce realgal`` fits
it (the evidence's source choice, then the best fit); then, at that basis, the minimum of
-2 ln Z(theta_E) on a 17-point grid of -5..+3 sigma around the truth is found (a parabola
through the lowest three) for the evidence's prior and for priors 10x, 100x and 1000x wider in
sigma, and for one amplitude per order (31 hyperparameters, by the evidence at the fitted
theta_E).  Reported in units of the fit's curvature sigma: a noise-free fit of an exact model
sits at 0.  Writes ``docs/reproduction/source_prior_bias.{json,md}``.
"""

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
WIDEN = (1.0, 10.0, 100.0, 1000.0)  # prior sigma times


def per_order(A, P, dWd, order, n_flat, u0):
    from scipy.optimize import minimize

    from nsmass.inference.source import order_prior_neg2lnz

    K = order.size

    def f(u):
        lam = np.concatenate([np.exp(-2 * u[order]), np.zeros(n_flat)])
        v, g = order_prior_neg2lnz(A, P, dWd, lam)
        g = g[:K] * lam[:K]
        return v, np.bincount(order, weights=-2 * g, minlength=u0.size)

    r = minimize(f, u0, jac=True, method="L-BFGS-B", bounds=[(u0.min() - 10, u0.max() + 10)] * u0.size)
    return r.x


def vertex(x, f):
    f = np.asarray(f)
    j = min(max(int(np.argmin(f)), 1), len(f) - 2)
    c = np.polyfit(x[j - 1:j + 2], f[j - 1:j + 2], 2)
    return float(-c[1] / (2 * c[0]))


def study(i, seed):
    import jax

    jax.config.update("jax_enable_x64", True)
    from nsmass.inference.source import _source_setup, normal_at_beta, order_prior_neg2lnz
    from nsmass.model.shapelets import ShapeletBasis
    from nsmass.observation.exposure import ImageData
    from nsmass.studies import realgal as R

    data, truth = R.draw_image(i, seed, ROOT.parent / "shared" / "data" / "galaxies")
    mu = data.variance - R.SKY
    nf = ImageData(mu, mu + R.SKY, R.PIX, psf=data.psf)
    fit = R.fit_image(nf, truth, "auto")
    ch = fit["chosen"]
    lens_light = "point" if truth["lens_flux"] else None
    inst, args, point = _source_setup(nf, truth["lens_pix"], None, lens_light)
    b = ShapeletBasis(ch["beta"], ch["nmax"], "triangular")
    n1, n2 = b.indices
    order = (n1 + n2).astype(int)
    static = dict(n1=tuple(int(v) for v in n1), n2=tuple(int(v) for v in n2), n_max=b.n_max, instrument=inst)
    t0, sig = truth["theta_e"], fit["sigma"]
    x = np.linspace(-5, 3, 17)
    normals = [tuple(np.asarray(v) for v in normal_at_beta(b.beta, *args, float(t0 + sig * xi), point, **static))
               for xi in x]
    law = ch["amplitude"] * (1.0 + np.arange(b.n_max + 1)) ** -ch["decay"]
    n_flat = len(normals[0][1]) - b.size
    out = {"index": i, "seed": seed, "galaxy": truth["galaxy"], "band": truth["band"], "nmax": b.n_max,
           "decay": ch["decay"], "fit_pull": (fit["theta_e"] - t0) / sig}
    for w in WIDEN:
        lam = np.concatenate([1.0 / (w * law[order]) ** 2, np.zeros(n_flat)])
        out[f"x{w:g}"] = vertex(x, [order_prior_neg2lnz(A, P, float(d), lam)[0] for A, P, d in normals])
    jfit = int(np.argmin(np.abs(t0 + sig * x - fit["theta_e"])))
    A, P, d = normals[jfit]
    u = per_order(A, P, float(d), order, n_flat, np.log(law))
    lam = np.concatenate([np.exp(-2 * u[order]), np.zeros(n_flat)])
    out["per_order"] = vertex(x, [order_prior_neg2lnz(A, P, float(d), lam)[0] for A, P, d in normals])
    out["per_order_over_law"] = [float(v) for v in np.exp(u) / law]
    return out


def markdown(rows):
    lines = ["# The source model's share of the real-galaxy pulls (noise-free fits)", "",
             "Written by `benchmarks/studies/source_prior_bias.py` (do not edit by hand). Each image of "
             "`nsmass reproduce realgal` without its noise: where -2 ln Z(theta_E) is lowest, in sigma from the "
             "truth, for the evidence's order-law prior, the same prior 10x/100x/1000x wider, and one amplitude "
             "per order. An exact model would give 0 in every column.", "",
             "| image | galaxy | band | n_max | decay | evidence's prior | 10x wider | 100x | 1000x | per order |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['index']} | {r['galaxy']} | {r['band']} | {r['nmax']} | {r['decay']:.2f} | "
                     f"{r['x1']:+.2f} | {r['x10']:+.2f} | {r['x100']:+.2f} | {r['x1000']:+.2f} | "
                     f"{r['per_order']:+.2f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    idx = [int(v) for v in sys.argv[1].split(",")]
    seed = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    path = ROOT / "docs" / "reproduction" / "source_prior_bias.json"
    rows = {(r["index"], r["seed"]): r for r in (json.loads(path.read_text()) if path.exists() else [])}
    for i in idx:
        r = study(i, seed)
        rows[(i, seed)] = r
        print(r, flush=True)
        path.write_text(json.dumps(sorted(rows.values(), key=lambda r: (r["seed"], r["index"])), indent=1) + "\n")
    text = markdown(sorted(rows.values(), key=lambda r: (r["seed"], r["index"])))
    (ROOT / "docs" / "reproduction" / "source_prior_bias.md").write_text(text)
    print(text)
