"""Study: the real-galaxy fits that run to the end of the theta_E range -- the search's doing
or the source model's?

    .venv/bin/python benchmarks/studies/range_end.py [RUN_DIR ...]

For every ``--models auto`` fit of the given ``nsmass reproduce realgal`` runs (default: every
run under docs/reproduction) that ran to an end of the theta_E range (``limit95`` set), the
image is drawn again (its run's seed, sources and photons) and the evidence's source model
chosen as the fit chose it (the pilot theta_E, the n_max ladder).  Then ``-2 ln Z`` with the
basis held and the prior refitted (:func:`~nsmass.inference.source.refine_choice`) at the
pilot's theta_E and at the true one, and the whole ladder run again at the true theta_E.  If
the true theta_E's evidence is the higher (``-2 ln Z`` lower), a search that found the better
basin would have fitted it; if it is the lower, the source model prefers the range's end (the
source holding the lensing) and no search fixes that.  Writes
``docs/reproduction/range_end.{json,md}``.
"""

import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
REPRO = ROOT / "docs" / "reproduction"


def study(run_dir):
    """The rows of one run's fits at the range's end."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from nsmass.inference.source import choose_source, refine_choice
    from nsmass.studies.realgal import PHOTONS, THETA_RANGE, draw_image

    j = json.loads((Path(run_dir) / "realgal.json").read_text())
    sources, photons = tuple(j.get("sources", ("aegis",))), float(j.get("photons", PHOTONS))
    lo, hi = THETA_RANGE
    rows = []
    for i, r in enumerate(j["rows"]):
        fit = r["fits"].get("auto")
        if not fit or not fit.get("limit95"):
            continue
        data, truth = draw_image(i, j["seed"], ROOT / "tests" / "data" / "galaxies", sources=sources, photons=photons)
        if truth != r["truth"]:
            raise SystemExit(f"{run_dir} image {i}: the redrawn image is not the run's ({truth} != {r['truth']})")
        light = "point" if truth["lens_flux"] else None
        ch = choose_source(data, truth["lens_pix"], math.sqrt(lo * hi), lens_light=light, theta_range=(lo, hi))
        at = {k: refine_choice(ch, data, truth["lens_pix"], t, lens_light=light)[0].neg2lnz
              for k, t in (("pilot", ch.theta_pilot), ("true", truth["theta_e"]))}
        again = choose_source(data, truth["lens_pix"], truth["theta_e"], lens_light=light)
        rows.append({"run": Path(run_dir).resolve().relative_to(ROOT).as_posix(), "seed": j["seed"], "index": i,
                     "photons": photons, "galaxy": truth["galaxy"], "theta_true": truth["theta_e"],
                     "theta_fit": fit["theta_e"], "limit95": fit["limit95"], "theta_pilot": ch.theta_pilot,
                     "nmax": ch.basis.n_max, "neg2lnz_pilot": at["pilot"], "neg2lnz_true": at["true"],
                     "nmax_true": again.basis.n_max, "neg2lnz_ladder_true": again.neg2lnz})
        print(rows[-1], flush=True)
    return rows


def markdown(rows):
    worse = [r for r in rows if min(r["neg2lnz_true"], r["neg2lnz_ladder_true"]) > r["neg2lnz_pilot"]]
    lines = ["# Real-galaxy fits at the end of the theta_E range", "",
             "Written by `benchmarks/studies/range_end.py` (do not edit by hand). Every `--models auto` fit of the "
             "realgal runs under docs/reproduction that ran to an end of the theta_E range (warned; its one-sided "
             "95 % limit `limit95`), drawn again and its source model chosen again as the fit chose it. -2 ln Z "
             "with the basis held and the prior refitted at the pilot's theta_E and at the true one, and with the "
             "whole n_max ladder run again at the true theta_E: where the truth's is higher (lower -2 ln Z) a "
             "better search would have found it; where it is lower the source model itself prefers the range's "
             "end (the source holds the lensing), whatever the search.", "",
             f"Of {len(rows)} such fits, {len(worse)} have the truth's evidence the lower with either prior "
             f"(the model's preference), {len(rows) - len(worse)} the higher (the search's). Their limits hold the "
             f"truth in {sum(1 for r in rows if _holds(r))} of {len(rows)}.", "",
             "| run | image | photons | galaxy | true [mas] | pilot [mas] | limit95 [mas] | n_max | -2 ln Z at pilot | "
             "at truth (prior refitted) | ladder at truth (n_max) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lim = r["limit95"]
        lines.append(f"| {r['run']} | {r['index']} | {r['photons']:.3g} | {r['galaxy']} | {1e3 * r['theta_true']:.2f} | "
                     f"{1e3 * r['theta_pilot']:.2f} | {lim['kind']} {1e3 * lim['theta_e']:.2f} | {r['nmax']} | "
                     f"{r['neg2lnz_pilot']:.1f} | {r['neg2lnz_true']:.1f} ({r['neg2lnz_true'] - r['neg2lnz_pilot']:+.1f}) "
                     f"| {r['neg2lnz_ladder_true']:.1f} ({r['nmax_true']}) |")
    return "\n".join(lines) + "\n"


def _holds(r):
    lim = r["limit95"]
    return lim["theta_e"] is not None and (r["theta_true"] < lim["theta_e"]) == (lim["kind"] == "upper")


if __name__ == "__main__":
    from nsmass.observation.io import atomic_write_text

    runs = sys.argv[1:] or sorted(str(p.parent) for p in REPRO.rglob("realgal.json"))
    rows = [row for d in runs for row in study(d)]
    atomic_write_text(REPRO / "range_end.json", json.dumps(rows, indent=1) + "\n")
    text = markdown(rows)
    atomic_write_text(REPRO / "range_end.md", text)
    print(text)
