"""Calibrate the source model's systematic floor on theta_E from real-galaxy study runs.

    .venv/bin/python benchmarks/calibrate_source_systematic.py RUN_DIR [RUN_DIR ...]

Each RUN_DIR is the ``--out`` of ``nsmass reproduce realgal`` (its ``realgal.jsonl``, or the
``realgal.json`` it wrote: the shipped calibration is
``calibrate_source_systematic.py docs/reproduction docs/reproduction/realgal_seed1``).  For
each source model the runs fitted, the smallest fraction ``f`` for which
``sigma_total^2 = sigma_stat^2 + (f theta_E)^2`` makes the 68 % (1 sigma_total) interval cover
68 % of all the images, and ``f95`` for the 95 % (1.96 sigma_total) interval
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


def markdown(cal):
    """``source_systematic.md`` from the JSON it is written with."""
    seeds = sorted({s for d in cal.values() for s in d["seeds"]})
    md = ["# The source model's systematic floor on theta_E", "",
          "Written by `benchmarks/calibrate_source_systematic.py` (do not edit by hand) from the "
          f"`nsmass reproduce realgal` runs of seeds {', '.join(map(str, seeds))}: "
          "sigma_total^2 = sigma_stat^2 + (f theta_E)^2, f the smallest fraction for which the 68 % interval "
          "(1 sigma_total) covers 68 % of these images and f95 the same for the 95 % interval (1.96 sigma_total) "
          "(nsmass.inference.systematics). "
          "A run with another seed checks it on images it was not calibrated on (docs/reproduction/realgal_heldout/).", "",
          "| source model | images | f | f95 | 68 % coverage, stat / total | 95 % coverage, stat / total |",
          "|---|---|---|---|---|---|"]
    for model, d in cal.items():
        md.append(f"| {model} | {d['n_images']} | {d['fraction']:.4f} | {d['fraction95']:.4f} | "
                  f"{d['coverage68_stat']:.0%} / "
                  f"{d['coverage68']:.0%} | {d['coverage95_stat']:.0%} / {d['coverage95']:.0%} |")
    return "\n".join(md) + "\n"


def main(dirs):
    from nsmass.inference.systematics import SYSTEMATIC_FILE, calibrate_fraction, coverage, total_errors
    from nsmass.observation.io import atomic_write_text

    rows, seeds = [], []
    for d in dirs:
        log = Path(d) / "realgal.jsonl"
        if log.exists():  # a run folder
            lines = [json.loads(s) for s in log.read_text().splitlines() if s.strip()]
            head, body = lines[0], lines[1:]
        else:  # a folder of docs/reproduction: the run's realgal.json
            j = json.loads((Path(d) / "realgal.json").read_text())
            head, body = {"seed": j["seed"], "quick": j["quick"]}, j["rows"]
        if head.get("quick"):
            raise SystemExit(f"{d} is a --quick run (21x21): calibrate on the full study")
        seeds.append(int(head["seed"]))
        rows += body
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"two runs with the same seed ({seeds}): the same images twice")
    out = {}
    for model in CALIBRATED:
        use = [r for r in rows if model in r["fits"]]
        if not use:
            continue
        t = np.array([r["truth"]["theta_e"] for r in use])
        f = [r["fits"][model] for r in use]
        th = np.array([x["theta_e"] for x in f])
        em, ep = np.array([x["err_minus"] for x in f]), np.array([x["err_plus"] for x in f])
        frac = calibrate_fraction(t, th, em, ep, levels=((0.68, 1.0),))
        frac95 = calibrate_fraction(t, th, em, ep, levels=((0.95, 1.96),))
        tm, tp = total_errors(th, em, ep, frac)
        tm95, tp95 = total_errors(th, em, ep, frac95)
        out[model] = {"fraction": frac, "fraction95": frac95, "n_images": len(use), "seeds": seeds,
                      "coverage68": coverage(t, th, tm, tp, 1.0), "coverage95": coverage(t, th, tm95, tp95, 1.96),
                      "coverage68_stat": coverage(t, th, em, ep, 1.0), "coverage95_stat": coverage(t, th, em, ep, 1.96),
                      "written_by": "benchmarks/calibrate_source_systematic.py"}
    atomic_write_text(SYSTEMATIC_FILE, json.dumps(out, indent=2) + "\n")
    text = markdown(out)
    atomic_write_text(ROOT / "docs" / "reproduction" / "source_systematic.md", text)
    print(text)


if __name__ == "__main__":
    main(sys.argv[1:])
