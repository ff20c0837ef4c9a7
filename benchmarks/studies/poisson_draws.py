"""Study: are the Poisson draws Poisson at the counts of a sky-dominated pixel?

Run (~1 min):

    .venv/bin/python benchmarks/studies/poisson_draws.py

For each rate, ``N`` draws from ``jax.random.poisson`` (float32 rejection test inside) and
from :func:`nsmass.model.core.poisson.poisson` (the same algorithm in float64), against the
exact pmf: mean - lam and var/lam - 1 with their standard errors, and a chi^2 of 40
equiprobable bins (``tests/model/test_poisson.binned_chi2``) with its p-value.  Written to
``benchmarks/results/poisson_draws.json``.  The paper's 71 x 71 set-up has ~8,700 sky counts
per pixel; the tests' 21 x 21 images with the paper's photons ~85,000.
"""
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE.parent / "tests" / "model"))
from test_poisson import binned_chi2  # noqa: E402

from nsmass.model.core.poisson import poisson  # noqa: E402

N = 4_000_000
RATES = (500.0, 5000.0, 8700.0, 20000.0, 40000.0, 85000.0, 1e6)


def main():
    jax.config.update("jax_enable_x64", True)
    samplers = {"jax.random.poisson": jax.jit(lambda k, lam: jax.random.poisson(k, lam)),
                "nsmass": jax.jit(lambda k, lam: poisson(k, lam))}
    rows = []
    for i, lam in enumerate(RATES):
        for name, f in samplers.items():
            t0 = time.perf_counter()
            x = np.asarray(f(jax.random.PRNGKey(i + 1), jnp.full((N,), lam)), dtype=float)  # independent rows
            seconds = time.perf_counter() - t0
            c, dof, p = binned_chi2(x, lam)
            row = {"sampler": name, "lam": lam, "n": N, "mean_minus_lam": x.mean() - lam, "mean_se": np.sqrt(lam / N),
                   "var_over_lam_minus_1": x.var() / lam - 1, "var_se": np.sqrt(2.0 / N), "chi2": c, "dof": dof,
                   "p": p, "seconds": seconds}
            rows.append(row)
            print(f"{name:20s} lam {lam:9.0f}: mean-lam {row['mean_minus_lam']:+7.3f} (se {row['mean_se']:.3f})  "
                  f"var/lam-1 {row['var_over_lam_minus_1']:+.5f} (se {row['var_se']:.5f})  chi2 {c:6.1f}/{dof}  "
                  f"p {p:.2g}")
    out = HERE / "results" / "poisson_draws.json"
    sys.path.insert(0, str(HERE))
    from _results import write_results

    write_results(out, {"jax": jax.__version__, "rows": rows}, markdown)
    print(f"written {out}")


def markdown(res):
    """``poisson_draws.md``: one run's ``poisson_draws.json``."""
    md = ["# Poisson draws at the counts of a sky-dominated pixel", "",
          f"Written by `benchmarks/studies/poisson_draws.py` (do not edit by hand) from `poisson_draws.json` (jax "
          f"{res['jax']}): {res['rows'][0]['n']:,} draws per rate against the exact pmf; chi^2 of equiprobable bins.", "",
          "| sampler | rate | mean - rate (se) | var / rate - 1 (se) | chi^2 / dof | p |", "|---|---|---|---|---|---|"]
    for r in res["rows"]:
        md.append(f"| {r['sampler']} | {r['lam']:g} | {r['mean_minus_lam']:+.3f} ({r['mean_se']:.3f}) | "
                  f"{r['var_over_lam_minus_1']:+.5f} ({r['var_se']:.5f}) | {r['chi2']:.1f} / {r['dof']} | {r['p']:.2g} |")
    return "\n".join(md) + "\n"


if __name__ == "__main__":
    main()
