"""Sampling efficiency of the Bayesian model, paper set-up (71x71, square n_max=21 = 484
shapelets, theta_E = 0.005", lens fixed at (2.5, -2.5) pixels, sky known).

Run:  .venv/bin/python benchmarks/bench_sampling.py [--quick] [--out benchmarks/results/sampling.json]

Reports, in one run on one machine:
1. value-and-gradient of the full model's log density vs one forward lensed image
   (target <= 3x);
2. full NUTS with the Laplace (MAP-Hessian) dense mass matrix vs numpyro's adapted
   diagonal mass matrix: ESS(theta_E) and ESS(worst coefficient) (bulk, ArviZ) per 1000
   gradient evaluations, counted over the sampling phase and over warmup + sampling
   (targets with the Laplace matrix: >= 30 and >= 10 per 1000 gradients);
3. wall time of the full and the collapsed model for 4 chains x 1000 draws (300 warmup).
The diagonal run uses 1 chain x 150 warmup x 150 draws and max tree depth 8 to bound its
cost (it saturates the tree otherwise); its ESS rates are per gradient, so comparable.
"""

import argparse
import json
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import arviz as az  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.flatten_util import ravel_pytree  # noqa: E402
from numpyro.infer import init_to_value  # noqa: E402
from numpyro.infer.util import initialize_model  # noqa: E402

from nsmass.inference import nuts  # noqa: E402
from nsmass.model import PixelGrid, ShapeletBasis  # noqa: E402
from nsmass.model.bayes import LensModelSpec, default_coef_sigma  # noqa: E402
from _timing import median_time  # noqa: E402
from nsmass.model.image import lensed_image  # noqa: E402
from nsmass.model.priors import LensPrior, StrengthPrior  # noqa: E402
from nsmass.model.simulate import SimulationConfig, simulate  # noqa: E402


def ess_rates(res):
    s = res.samples()
    ess_t = float(np.ravel(az.ess(s["theta_e"], method="bulk"))[0])
    coef = s["coef"]
    ess_c = np.array([float(np.ravel(az.ess(coef[..., k], method="bulk"))[0]) for k in range(coef.shape[-1])])
    n_s, n_w = float(np.sum(res.grad_evals_sampling)), float(np.sum(res.grad_evals_warmup))
    ef = res.extra_fields()
    return {"ess_theta_e": ess_t, "ess_worst_coef": float(ess_c.min()), "worst_coef_index": int(ess_c.argmin()),
            "ess_theta_per_1000_grad_sampling": 1000 * ess_t / n_s,
            "ess_worst_coef_per_1000_grad_sampling": 1000 * ess_c.min() / n_s,
            "ess_theta_per_1000_grad_total": 1000 * ess_t / (n_s + n_w),
            "ess_worst_coef_per_1000_grad_total": 1000 * ess_c.min() / (n_s + n_w),
            "grad_evals_sampling": n_s, "grad_evals_warmup": n_w, "mean_steps_per_draw": float(ef["num_steps"].mean()),
            "divergences": int(ef["diverging"].sum()), "theta_e_mean": float(s["theta_e"].mean()),
            "theta_e_sd": float(s["theta_e"].std()), "wall_s": res.wall_s}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="tiny chains (smoke test of the script)")
    ap.add_argument("--out", default="benchmarks/results/sampling.json")
    a = ap.parse_args()
    grid = PixelGrid()
    cfg = SimulationConfig(theta_e=0.005, lens_pix=(2.5, -2.5), grid=grid)
    obs = simulate(cfg, 1)
    counts = np.asarray(obs.raw)
    spec = LensModelSpec(grid, ShapeletBasis(0.03, 21), default_coef_sigma(obs.image, grid.pixscale),
                         LensPrior(2.5, -2.5), StrengthPrior(), sky=float(obs.sky))
    out = {"machine": {"platform": platform.platform(), "processor": platform.processor(),
                       "jax": jax.__version__, "device": str(jax.devices()[0])}}

    # 1. gradient cost vs one forward image
    init, _ = nuts.initial_values(spec, counts)
    fn, kw, _ = nuts._model_and_kwargs(spec, counts, "full")
    info = initialize_model(jax.random.PRNGKey(0), fn, model_kwargs=kw, init_strategy=init_to_value(values=init))
    q0, unravel = ravel_pytree(info.param_info.z)
    vg = jax.jit(jax.value_and_grad(lambda q: info.potential_fn(unravel(q))))
    x, y = (jnp.asarray(v) for v in grid.coordinates())
    coef = jnp.asarray(init["coef"])
    fwd = jax.jit(lambda a, t: lensed_image(x, y, spec.basis, a, 0.01, -0.01, t))
    t_vg = median_time(lambda: vg(q0), 30, warm=2)
    t_fwd = median_time(lambda: fwd(coef, 0.005), 30, warm=2)
    out["gradient_cost"] = {"value_and_grad_ms": 1e3 * t_vg, "forward_image_ms": 1e3 * t_fwd, "ratio": t_vg / t_fwd}
    print(json.dumps(out["gradient_cost"]))

    big = nuts.SamplerConfig(chains=4, warmup=300, samples=1000, progress=False)
    diag = nuts.SamplerConfig(chains=1, warmup=150, samples=150, mass_matrix="diagonal", max_tree_depth=8,
                              progress=False)
    if a.quick:
        big = nuts.SamplerConfig(chains=2, warmup=50, samples=50, progress=False)
        diag = nuts.SamplerConfig(chains=1, warmup=30, samples=30, mass_matrix="diagonal", max_tree_depth=5,
                                  progress=False)
    for name, model, c in (("full_laplace", "full", big), ("collapsed", "collapsed", big),
                           ("full_diagonal", "full", diag)):
        t0 = time.perf_counter()
        res = nuts.sample_posterior(spec, counts, model=model, config=c,
                                    variance=np.asarray(obs.variance) if model == "collapsed" else None)
        wall = time.perf_counter() - t0
        if model == "full":
            out[name] = ess_rates(res)
        else:
            s = res.samples()
            n = float(np.sum(res.grad_evals_sampling))
            ess = float(np.ravel(az.ess(s["theta_e"], method="bulk"))[0])
            out[name] = {"ess_theta_e": ess, "ess_theta_per_1000_grad_sampling": 1000 * ess / n,
                         "theta_e_mean": float(s["theta_e"].mean()), "theta_e_sd": float(s["theta_e"].std()),
                         "divergences": int(res.extra_fields()["diverging"].sum()), "wall_s": res.wall_s}
        out[name]["config"] = c.to_dict()
        out[name]["total_wall_s"] = wall
        print(name, json.dumps(out[name]))
    from _results import write_results

    write_results(a.out, out, markdown)


def markdown(res):
    """``sampling.md``: one run's ``sampling.json``."""
    g = res["gradient_cost"]
    md = ["# Sampling the paper's set-up with NUTS", "",
          f"Written by `benchmarks/bench_sampling.py` (do not edit by hand) from `sampling.json`: jax "
          f"{res['machine']['jax']} on {res['machine']['device']}; theta_E = 0.005\", lens fixed at (2.5, -2.5), 484 "
          "shapelets, sky known.", "",
          f"Value and gradient of the full model's log density: {g['value_and_grad_ms']:.2f} ms, against "
          f"{g['forward_image_ms']:.2f} ms for one forward lensed image: {g['ratio']:.2f}x (target <= 3x).", "",
          "| run | chains x (warmup + draws) | max tree depth | steps / draw | ESS theta_E | ESS worst coefficient | "
          "ESS per 1000 gradients, sampling (theta_E / worst) | incl. warmup | theta_E | MAP / warmup / sampling [s] | "
          "wall [s] |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    names = {"full_laplace": "full model, Laplace mass matrix (MAP Hessian, fixed)",
             "full_diagonal": "full model, diagonal mass matrix (adapted, numpyro's default)",
             "collapsed": "collapsed model, Laplace mass matrix"}
    for key in ("full_laplace", "full_diagonal", "collapsed"):
        r = res.get(key)
        if r is None:
            continue
        c, w = r["config"], r["wall_s"]
        worst = f"{r['ess_worst_coef']:.3g}" if "ess_worst_coef" in r else "-"
        rate = (f"{r['ess_theta_per_1000_grad_sampling']:.3g} / {r['ess_worst_coef_per_1000_grad_sampling']:.3g}"
                if "ess_worst_coef" in r else f"{r['ess_theta_per_1000_grad_sampling']:.3g} / -")
        total = (f"{r['ess_theta_per_1000_grad_total']:.3g} / {r['ess_worst_coef_per_1000_grad_total']:.3g}"
                 if "ess_theta_per_1000_grad_total" in r else "-")
        steps = f"{r['mean_steps_per_draw']:.0f}" if "mean_steps_per_draw" in r else "-"
        md.append(f"| {names[key]} | {c['chains']} x ({c['warmup']} + {c['samples']}) | {c['max_tree_depth']} | {steps} | "
                  f"{r['ess_theta_e']:.4g} | {worst} | {rate} | {total} | {1e3 * r['theta_e_mean']:.3f} +- "
                  f"{1e3 * r['theta_e_sd']:.3f} mas | {w['map_s']:.0f} / {w['warmup_s']:.0f} / {w['sampling_s']:.0f} | "
                  f"{r['total_wall_s']:.0f} |")
    md += ["", "Targets: ESS per 1000 gradients >= 30 for theta_E and >= 10 for the worst coefficient (full model, "
           "Laplace mass matrix)."]
    return "\n".join(md) + "\n"


if __name__ == "__main__":
    main()
