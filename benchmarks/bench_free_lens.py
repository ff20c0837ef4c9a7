"""The price of a free lens position (issue 10, "Speed"): one value and one gradient of the
log density, paper set-up (71x71, square n_max = 21 = 484 shapelets, theta_E = 0.005",
sky known, no PSF), for

* the collapsed model with the lens fixed (the far-field expansion, a few ms),
* the collapsed model with the lens free: the far-field series Taylor-expanded in the lens
  offset (``nsmass.inference.expansion_free``, the default) and the dense design at every
  call (``dense_free=True``, the path before it),
* the full model's potential (484 coefficients sampled), lens fixed and free.

Gradients as the samplers take them: forward mode for the collapsed model (few
parameters, a Cholesky inside), reverse mode for the full model.  Median of repeated
calls after compilation; ``collapsed_*_build_s`` is the likelihood's set-up (tables and
compilation, with its first value) and ``collapsed_free_rebuild_s`` the free-lens set-up
again for another image of the same size.

Run:  .venv/bin/python benchmarks/bench_free_lens.py [--out benchmarks/results/free_lens.json]
"""

import argparse
import json
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from nsmass.inference.collapsed import CollapsedLikelihood  # noqa: E402
from nsmass.model import ShapeletBasis  # noqa: E402
from nsmass.model.bayes import LensModelSpec, default_coef_sigma, lens_model  # noqa: E402
from nsmass.model.priors import LensPrior, StrengthPrior  # noqa: E402
from nsmass.model.simulate import SimulationConfig, simulate  # noqa: E402
from _timing import median_time  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    ap.add_argument("--nuts", action="store_true",
                    help="also time NUTS (1 chain x (200 + 200), lens prior 0.01 pixel as in issue 10) for the collapsed "
                         "model with a free lens and the full model")
    a = ap.parse_args()
    cfg = SimulationConfig()
    obs = simulate(cfg, 1)
    raw, sky = np.asarray(obs["raw"], float), float(obs["sky"])
    basis = ShapeletBasis(0.03, 21)
    sigma = default_coef_sigma(np.asarray(obs["image"]), cfg.grid.pixscale)
    out = {"machine": platform.platform(), "jax": jax.__version__, "npix": cfg.grid.npix, "shapelets": basis.size}
    p = jnp.array([0.005, 2.5 * 0.004, -2.5 * 0.004])
    for name, sig in (("fixed", 0.0), ("free", 0.25)):
        spec = LensModelSpec(cfg.grid, basis, sigma, LensPrior(2.5, -2.5, sig), StrengthPrior("theta_e", 0, 0.02),
                             sky=sky)
        t0 = time.perf_counter()
        lk = CollapsedLikelihood(spec, raw, theta_max=0.008)
        jax.block_until_ready(lk(0.005, *cfg.grid.pix_to_arcsec(2.5, -2.5), sky).neg2lnl)
        out[f"collapsed_{name}_build_s"] = time.perf_counter() - t0  # tables + compilation + one value
        if sig > 0:  # another image of this size: the tables' program is reused, the evaluation recompiled
            t0 = time.perf_counter()
            again = CollapsedLikelihood(spec, raw + 1.0, theta_max=0.008)
            jax.block_until_ready(again(0.005, *cfg.grid.pix_to_arcsec(2.5, -2.5), sky).neg2lnl)
            out["collapsed_free_rebuild_s"] = time.perf_counter() - t0
        f = jax.jit(lambda q, lk=lk: lk.log_likelihood(q[0], q[1], q[2], sky))
        g = jax.jit(jax.jacfwd(lambda q, lk=lk: lk.log_likelihood(q[0], q[1], q[2], sky)))
        out[f"collapsed_{name}_value_s"] = median_time(lambda: f(p))
        out[f"collapsed_{name}_grad_s"] = median_time(lambda: g(p))
        if sig > 0:
            dense = CollapsedLikelihood(spec, raw, theta_max=0.008, dense_free=True)
            fd = jax.jit(lambda q: dense.log_likelihood(q[0], q[1], q[2], sky))
            gd = jax.jit(jax.jacfwd(lambda q: dense.log_likelihood(q[0], q[1], q[2], sky)))
            out["collapsed_free_dense_value_s"] = median_time(lambda: fd(p))
            out["collapsed_free_dense_grad_s"] = median_time(lambda: gd(p))
            out["free_value_abs_diff"] = float(abs(f(p) - fd(p)))
        # the full model's log density in its own parameters (coefficients + theta_E [+ lens])
        from numpyro.infer.util import log_density

        coef = jnp.zeros(basis.size) + 1.0
        params = {"coef": coef, "theta_e": jnp.asarray(0.005)}
        if sig > 0:
            params.update(lens_x=jnp.asarray(2.5), lens_y=jnp.asarray(-2.5))
        data = jnp.asarray(np.round(raw))
        lp = jax.jit(lambda q, spec=spec: log_density(lens_model, (), {"spec": spec.replace(keep_image=False),
                                                                        "data": data}, q)[0])
        gl = jax.jit(jax.grad(lambda q, spec=spec: log_density(lens_model, (), {"spec": spec.replace(keep_image=False),
                                                                                  "data": data}, q)[0]))
        out[f"full_{name}_value_s"] = median_time(lambda: lp(params))
        out[f"full_{name}_grad_s"] = median_time(lambda: gl(params))
    out["free_over_fixed_collapsed_grad"] = out["collapsed_free_grad_s"] / out["collapsed_fixed_grad_s"]
    out["dense_over_series_free_grad"] = out["collapsed_free_dense_grad_s"] / out["collapsed_free_grad_s"]
    if a.nuts:
        from nsmass.inference.nuts import SamplerConfig, sample_posterior

        spec = LensModelSpec(cfg.grid, basis, sigma, LensPrior(2.5, -2.5, 0.01), StrengthPrior("theta_e", 0, 0.02),
                             sky=sky)
        conf = SamplerConfig(chains=1, warmup=200, samples=200, progress=False)
        for model in ("collapsed", "full"):
            t0 = time.perf_counter()
            res = sample_posterior(spec, np.round(raw) if model == "full" else raw, model=model, config=conf)
            out[f"nuts_{model}_free_wall_s"] = time.perf_counter() - t0
            out[f"nuts_{model}_free_grad_evals"] = int(np.sum(res.grad_evals_warmup) + np.sum(res.grad_evals_sampling))
            th = res.samples()["theta_e"]
            out[f"nuts_{model}_free_theta"] = [float(th.mean()), float(th.std())]
    print(json.dumps(out, indent=2))
    if a.out:
        from _results import write_results

        write_results(a.out, out, markdown)


def markdown(res):
    """``free_lens.md``: one run's ``free_lens.json``."""
    def ms(k):
        return f"{1e3 * res[k]:.1f}"

    md = ["# The price of a free lens position", "",
          f"Written by `benchmarks/bench_free_lens.py` (do not edit by hand) from `free_lens.json`: jax {res['jax']}, "
          f"{res['npix']} pixels, {res['shapelets']} shapelets, theta_E = 0.005\", sky known, no PSF. Median of repeated "
          "calls after compilation; gradients as the samplers take them (forward mode for the collapsed model, "
          "reverse for the full one).", "",
          "| model, lens | value [ms] | gradient [ms] |", "|---|---|---|",
          f"| collapsed, lens fixed (far-field expansion) | {ms('collapsed_fixed_value_s')} | {ms('collapsed_fixed_grad_s')} |",
          f"| collapsed, lens free (the series in the lens offset, the default) | {ms('collapsed_free_value_s')} | "
          f"{ms('collapsed_free_grad_s')} |",
          f"| collapsed, lens free, dense design (`dense_free=True`) | {ms('collapsed_free_dense_value_s')} | "
          f"{ms('collapsed_free_dense_grad_s')} |",
          f"| full (coefficients sampled), lens fixed | {ms('full_fixed_value_s')} | {ms('full_fixed_grad_s')} |",
          f"| full, lens free | {ms('full_free_value_s')} | {ms('full_free_grad_s')} |", "",
          f"- The series against the dense design, lens free: {res['dense_over_series_free_grad']:.1f}x faster per "
          f"gradient; |Delta(-2 ln L)| between them {res['free_value_abs_diff']:.1e} at the test point; a free lens costs "
          f"{res['free_over_fixed_collapsed_grad']:.2f}x a fixed one.",
          f"- Set-up (tables, compilation, first value): lens fixed {res['collapsed_fixed_build_s']:.1f} s, lens free "
          f"{res['collapsed_free_build_s']:.1f} s, free again for another image of the same size "
          f"{res['collapsed_free_rebuild_s']:.1f} s."]
    if "nuts_collapsed_free_wall_s" in res:
        md += ["", "NUTS, lens free (prior 0.01 pixel), 1 chain x (200 warmup + 200 draws), everything included "
               "(analytic start, MAP, Hessian, tables, compilation):", "",
               "| model | wall [s] | gradients | theta_E [mas] |", "|---|---|---|---|"]
        for m in ("collapsed", "full"):
            th = res[f"nuts_{m}_free_theta"]
            md.append(f"| {m} | {res[f'nuts_{m}_free_wall_s']:.0f} | {res[f'nuts_{m}_free_grad_evals']} | "
                      f"{1e3 * th[0]:.3f} +- {1e3 * th[1]:.3f} |")
    return "\n".join(md) + "\n"


if __name__ == "__main__":
    main()
