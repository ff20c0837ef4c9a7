"""4 NUTS chains: one after another, vectorised (one vmapped program) or in parallel (one
CPU device per chain), each in a fresh process (host devices exist only if made before JAX
starts).  The paper's Fig. 1 image on 31 x 31 pixels, 81 shapelets, the full model, 4 x
(300 + 300); the wall times of the chains (compile included) and of the whole command.

    .venv/bin/python benchmarks/bench_chains.py [--out results.json]
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

NSMASS = str(Path(sys.executable).parent / "nsmass")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    ap.add_argument("--model", default="full")
    a = ap.parse_args()
    d = Path(tempfile.mkdtemp(prefix="bench-chains-"))
    img = d / "sim.fits"
    subprocess.run([NSMASS, "simulate", "--theta-e", "0.005", "--lens-pix", "2.5", "-2.5", "--npix", "31", "--seed",
                    "1", "--out", str(img)], check=True, capture_output=True)
    out = {"model": a.model, "chains": 4, "warmup": 300, "samples": 300}
    import arviz as az

    for method in ("sequential", "vectorized", "parallel"):
        nc = d / f"{method}.nc"
        t = time.perf_counter()
        subprocess.run([NSMASS, "sample", str(img), "--lens-pix", "2.5", "-2.5", "--nmax", "8", "--beta", "0.02",
                        "--distance-pc", "200", "--distance-err", "20pc", "--model", a.model, "--chains", "4", "--warmup", "300", "--samples", "300", "--chain-method",
                        method, "--ppc-draws", "0", "--no-progress", "--out", str(nc)], check=True, capture_output=True)
        wall = time.perf_counter() - t
        post = az.from_netcdf(nc).posterior
        w = json.loads(post.attrs["nsmass_wall_s"])
        th = post["theta_e"].values
        out[method] = {"command_s": wall, "chains_s": w.get("chains_s", w.get("warmup_s", 0) + w.get("sampling_s", 0)),
                       "theta_e_mean": float(th.mean()), "theta_e_sd": float(th.std())}
        print(method, out[method], flush=True)
    for m in ("vectorized", "parallel"):
        out[f"gain_{m}"] = out["sequential"]["chains_s"] / out[m]["chains_s"]
    print(json.dumps(out, indent=2))
    if a.out:
        from _results import write_results

        write_results(a.out, out, markdown)


def markdown(res):
    """``chains.md``: the table of one run's ``chains.json``."""
    md = ["# NUTS chains in parallel", "",
          f"Written by `benchmarks/bench_chains.py` (do not edit by hand) from `chains.json`: {res['chains']} chains x "
          f"({res['warmup']} warmup + {res['samples']} draws) of the {res['model']} model (31 x 31 pixels, 81 "
          "shapelets), each `--chain-method` in a fresh process, compilation included.", "",
          "| chain method | chains [s] | whole command [s] | vs sequential | theta_E [mas] |", "|---|---|---|---|---|"]
    seq = res["sequential"]["chains_s"]
    for key in ("sequential", "parallel", "vectorized"):
        r = res[key]
        md.append(f"| {key} | {r['chains_s']:.2f} | {r['command_s']:.1f} | {seq / r['chains_s']:.2f}x | "
                  f"{1e3 * r['theta_e_mean']:.3f} +- {1e3 * r['theta_e_sd']:.3f} |")
    return "\n".join(md) + "\n"


if __name__ == "__main__":
    main()
