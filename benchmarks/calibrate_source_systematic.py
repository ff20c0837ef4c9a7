"""Calibrate the source model's systematic floor on theta_E from real-galaxy study runs.

    .venv/bin/python benchmarks/calibrate_source_systematic.py RUN_DIR [RUN_DIR ...]

Each RUN_DIR is the ``--out`` of ``nsmass reproduce realgal`` (its ``realgal.jsonl``).  For
each source model the runs fitted, the smallest fraction ``f`` for which
``sigma_total^2 = sigma_stat^2 + (f theta_E)^2`` makes both the 68 % (1 sigma) and the 95 %
(1.96 sigma) intervals cover their share of all the images
(:func:`nsmass.inference.systematics.calibrate_fraction`).  The paper's flat-prior
shapelets are not calibrated (their misfit is warned instead).  Writes
``src/nsmass/inference/source_systematic.json`` (what ``scan`` reads) and
``docs/reproduction/source_systematic.md``.  Check the result on a run with another seed:
``nsmass reproduce realgal`` reports the coverage with the shipped floor and says whether
its images were among the calibration's.
"""

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CALIBRATED = ("auto",)


def main(dirs):
    from nsmass.inference.systematics import SYSTEMATIC_FILE, calibrate_fraction, coverage, total_errors
    from nsmass.observation.io import atomic_write_text

    rows, seeds = [], []
    for d in dirs:
        lines = [json.loads(s) for s in (Path(d) / "realgal.jsonl").read_text().splitlines() if s.strip()]
        head, body = lines[0], lines[1:]
        if head.get("quick"):
            raise SystemExit(f"{d} is a --quick run (21x21): calibrate on the full study")
        seeds.append(int(head["seed"]))
        rows += body
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"two runs with the same seed ({seeds}): the same images twice")
    out, md = {}, ["# The source model's systematic floor on theta_E", "",
                   "Written by `benchmarks/calibrate_source_systematic.py` (do not edit by hand) from the "
                   f"`nsmass reproduce realgal` runs of seeds {', '.join(map(str, seeds))}: "
                   "sigma_total^2 = sigma_stat^2 + (f theta_E)^2, f the smallest fraction for which the 68 % (1 sigma) and "
                   "95 % (1.96 sigma) intervals both cover their share of these images "
                   "(nsmass.inference.systematics).", "",
                   "| source model | images | f | 68 % coverage, stat / total | 95 % coverage, stat / total |",
                   "|---|---|---|---|---|"]
    for model in CALIBRATED:
        use = [r for r in rows if model in r["fits"]]
        if not use:
            continue
        t = np.array([r["truth"]["theta_e"] for r in use])
        f = [r["fits"][model] for r in use]
        th = np.array([x["theta_e"] for x in f])
        em, ep = np.array([x["err_minus"] for x in f]), np.array([x["err_plus"] for x in f])
        frac = calibrate_fraction(t, th, em, ep)
        tm, tp = total_errors(th, em, ep, frac)
        c = {k: (coverage(t, th, em, ep, s), coverage(t, th, tm, tp, s)) for k, s in ((68, 1.0), (95, 1.96))}
        out[model] = {"fraction": frac, "n_images": len(use), "seeds": seeds, "coverage68": c[68][1],
                      "coverage95": c[95][1], "written_by": "benchmarks/calibrate_source_systematic.py"}
        md.append(f"| {model} | {len(use)} | {frac:.4f} | {c[68][0]:.0%} / {c[68][1]:.0%} | "
                  f"{c[95][0]:.0%} / {c[95][1]:.0%} |")
    atomic_write_text(SYSTEMATIC_FILE, json.dumps(out, indent=2) + "\n")
    atomic_write_text(ROOT / "docs" / "reproduction" / "source_systematic.md", "\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main(sys.argv[1:])
