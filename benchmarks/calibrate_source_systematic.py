"""Calibrate the source model's systematic error on theta_E from real-galaxy study runs.

    .venv/bin/python benchmarks/calibrate_source_systematic.py RUN_DIR [RUN_DIR ...] [--check RUN_DIR ...]

Each RUN_DIR is the ``--out`` of ``nsmass reproduce realgal`` (its ``realgal.jsonl``, or the
``realgal.json`` it wrote).  The shipped calibration is::

    calibrate_source_systematic.py docs/reproduction docs/reproduction/realgal_seed1 \\
            docs/reproduction/realgal_photons5e5_seed12 docs/reproduction/realgal_photons8e6 \\
            docs/reproduction/realgal_photons8e6_seed9 \\
        --check docs/reproduction/realgal_heldout docs/reproduction/realgal_knots/seed3 \\
                docs/reproduction/realgal_knots/seed4 docs/reproduction/realgal_mixed \\
                docs/reproduction/realgal_seed6 docs/reproduction/realgal_photons5e5 \\
                docs/reproduction/realgal_photons1e6_seed13 docs/reproduction/realgal_photons4e6_seed11 \\
                docs/reproduction/realgal_photons8e6_seed10 docs/reproduction/realgal_photons1.5e5_seed14 \\
                docs/reproduction/realgal_seed15 docs/reproduction/realgal_photons8e6_seed16 \\
                docs/reproduction/realgal_photons5e5_seed17

The calibration runs come in strata of S/N (their photon counts).  For each source model the
runs fitted, first the centre: ``theta_E + b sigma_stat`` with ``b`` the pooled images' median of
``(true - theta_E) / sigma_stat`` (:func:`nsmass.inference.systematics.calibrate_shift`); then about
it ``sigma_total = hypot(s sigma_stat, f theta_E)`` with ``(s, f)`` from
:func:`nsmass.inference.systematics.calibrate_hybrid`: the pooled images' 68 % (1 sigma_total)
interval covers 68 %, and the floor makes every stratum's coverage as close to that as it can;
``(s95, f95)`` the same for the 95 % (1.96 sigma_total) interval, held to contain the 68 % one at
every sigma_stat / theta_E (``1.96 s95 >= s``, ``1.96 f95 >= f``).  The paper's flat-prior
shapelets are not calibrated (their misfit is warned instead).  The lens light's flux
(:func:`nsmass.inference.systematics.calibrate_flux`: a shift and a scale on its error) is
calibrated on the images of every run given, calibration and ``--check`` runs alike, and
checked run by run against the factors of all the other runs (leave one run out).

The ``--check`` runs (other seeds: images the factors never saw) measure the coverage the factors
give, next to a scale alone and a floor alone calibrated on the same images (the rules shipped
before), and the pulls' and relative errors' spread by S/N, by theta_E and by galaxy population
over every run given: why the rule is both.  Writes ``src/nsmass/inference/source_systematic.json``
(what ``scan`` reads), ``docs/reproduction/source_systematic_check.json`` and
``docs/reproduction/source_systematic.md``.
"""

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CALIBRATED = ("auto",)
CHECK_FILE = ROOT / "docs" / "reproduction" / "source_systematic_check.json"
THETA_BINS = (0.0, 0.006, 0.009, 1.0)  # fitted theta_E [arcsec]


def _load_runs(dirs):
    """``(rows, seeds, labels, photons)`` of the run folders; each row gains ``snr``, its image's
    expected total-flux S/N (:func:`nsmass.studies.realgal.study_snr`, at the run's photons)."""
    from nsmass.studies.realgal import PHOTONS, study_snr

    rows, seeds, labels, photons = [], [], [], []
    for d in dirs:
        log = Path(d) / "realgal.jsonl"
        if log.exists():  # a run folder
            lines = [json.loads(s) for s in log.read_text().splitlines() if s.strip()]
            head, body = lines[0], lines[1:]
        else:  # a folder of docs/reproduction: the run's realgal.json
            j = json.loads((Path(d) / "realgal.json").read_text())
            head, body = {"seed": j["seed"], "quick": j["quick"], "photons": j.get("photons", PHOTONS)}, j["rows"]
        if head.get("quick"):
            raise SystemExit(f"{d} is a --quick run (21x21): calibrate on the full study")
        seeds.append(int(head["seed"]))
        photons.append(float(head.get("photons", PHOTONS)))
        body = [r | {"snr": study_snr(r["truth"], photons[-1])} for r in body]
        labels.append(Path(d).resolve().relative_to(ROOT).as_posix() if Path(d).resolve().is_relative_to(ROOT)
                      else str(d))
        rows.append(body)
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"two runs with the same seed ({seeds}): the same images twice")
    return rows, seeds, labels, photons


def _arrays(rows, model):
    use = [r for r in rows if model in r["fits"]]
    f = [r["fits"][model] for r in use]
    return (np.array([r["truth"]["theta_e"] for r in use]), np.array([x["theta_e"] for x in f]),
            np.array([x["err_minus"] for x in f]), np.array([x["err_plus"] for x in f]),
            np.array([r["truth"]["galaxy"].startswith("GalSim") for r in use]))


def _fluxes(rows, model):
    """``(true, fitted, err)`` lens fluxes of the fits that fitted a lens light [photons]."""
    use = [(r["truth"]["lens_flux"], r["fits"][model]) for r in rows
           if model in r["fits"] and r["fits"][model].get("lens_flux") is not None
           and r["fits"][model].get("lens_flux_err")]
    return tuple(np.array(v, float) for v in zip(*[(t, f["lens_flux"], f["lens_flux_err"]) for t, f in use])) \
        if use else (np.zeros(0),) * 3


def _flux_coverages(t, f, e, fs):
    """The lens flux's coverage with its statistical error and with the shipped factors ``fs``
    (:class:`~nsmass.inference.systematics.FluxSystematic`), and the mean pull in the shipped
    error about the shipped centre."""
    c = f + fs.shift * e
    return {"n": int(t.size), "stat68": float(np.mean(np.abs(f - t) <= e)),
            "stat95": float(np.mean(np.abs(f - t) <= 1.96 * e)),
            "shipped68": float(np.mean(np.abs(c - t) <= fs.scale * e)),
            "shipped95": float(np.mean(np.abs(c - t) <= 1.96 * fs.scale95 * e)),
            "shipped_pull": float(np.mean((c - t) / (fs.scale * e)))}


def flux_cross_check(runs, n_cal, model="auto"):
    """The lens flux's factors checked run by run, each run against the factors calibrated on
    all the others (leave one run out): ``{runs: [...], pooled: {...}}``, each with its
    statistical and cross-checked coverages and mean pull; and ``calibration_only``: the
    factors of the first ``n_cal`` runs (the calibration's) on the others."""
    from nsmass.inference.systematics import calibrate_flux

    cal = _fluxes([r for *_, rw in runs[:n_cal] for r in rw], model)
    rest = _fluxes([r for *_, rw in runs[n_cal:] for r in rw], model)
    only = ({"n_cal": int(cal[0].size), **_flux_coverages(*rest, calibrate_flux(*cal))}
            if cal[0].size and rest[0].size else None)
    out, parts = [], []
    for i, (label, seed, rows) in enumerate(runs):
        fl = _fluxes(rows, model)
        others = _fluxes([r for j, (*_, rw) in enumerate(runs) if j != i for r in rw], model)
        if not (fl[0].size and others[0].size):
            continue
        c = _flux_coverages(*fl, calibrate_flux(*others))
        out.append({"run": label, "seed": seed, **c})
        parts.append(c)
    n = sum(c["n"] for c in parts)
    pooled = {"n": n, **{k: sum(c[k] * c["n"] for c in parts) / n
                         for k in ("stat68", "stat95", "shipped68", "shipped95", "shipped_pull")}}
    return {"runs": out, "pooled": pooled, "calibration_only": only}


def _rules(t, th, em, ep, shipped):
    """The shipped ``((s, f), (s95, f95))`` and, calibrated on the same images, a scale alone and
    a floor alone (on the statistical errors in quadrature): ``{name: ((s, f), (s95, f95))}``."""
    from nsmass.inference.systematics import calibrate_floor, calibrate_scale

    levels = ((0.68, 1.0), (0.95, 1.96))
    return {"shipped": shipped,
            "scale": tuple((calibrate_scale(t, th, em, ep, ((share, k),)), 0.0) for share, k in levels),
            "floor": tuple((1.0, calibrate_floor(t, th, em, ep, share, k)) for share, k in levels)}


def _coverages(t, th, em, ep, rules, shift=0.0):
    """Coverage of each rule (the shipped one about the centre shifted by ``shift`` sigma_stat)."""
    from nsmass.inference.systematics import calibrated_centre, coverage, total_errors

    out = {"n": int(t.size), "stat68": coverage(t, th, em, ep, 1.0), "stat95": coverage(t, th, em, ep, 1.96)}
    for name, ((s, f), (s95, f95)) in rules.items():
        c = calibrated_centre(th, em, ep, shift) if name == "shipped" else th
        out[f"{name}68"] = coverage(t, c, *total_errors(em, ep, s, f, c), 1.0)
        out[f"{name}95"] = coverage(t, c, *total_errors(em, ep, s95, f95, c), 1.96)
    # the mean pull in sigma_total about the shipped centre (the side towards the truth; fits without errors left out)
    c = calibrated_centre(th, em, ep, shift)
    side = np.where(c > t, *total_errors(em, ep, *rules["shipped"][0], c))
    pull = (c - t) / side
    out["shipped_pull"] = float(np.mean(pull[np.isfinite(pull)])) if np.isfinite(pull).any() else None
    return out


def _spread(t, th, em, ep):
    """68th percentiles of |pull| (in sigma_stat, the side towards the truth) and of
    |offset| / theta_E, and the median sigma_stat / theta_E."""
    side = np.where(th > t, em, ep)
    return {"n": int(t.size), "pull68": float(np.percentile(np.abs(th - t) / side, 68)),
            "rel68": float(np.percentile(np.abs(th - t) / th, 68)), "sigma_rel": float(np.median(side / th))}


def check(cal_rows, check_runs, shipped, model="auto", every_run=(), shift=0.0):
    """The held-out coverages of the ``shipped`` factors ``((s, f), (s95, f95))`` about the centre
    shifted by ``shift`` sigma_stat and of a scale alone and a floor alone calibrated on the same
    images (unshifted), and the spread tables (the check JSON).  ``every_run``: ``(photons, rows)``
    of the calibration runs, for the table by S/N."""
    t, th, em, ep, _ = _arrays(cal_rows, model)
    rules = _rules(t, th, em, ep, shipped)
    out = {"model": model, "shift": shift, **{f"{name}_rule": [list(r) for r in v] for name, v in rules.items()},
           "held_out": [], "by_snr": [], "by_theta": [], "by_population": []}
    every, by_photons = list(cal_rows), {}
    for ph, rows in every_run:
        by_photons.setdefault(ph, []).extend(rows)
    for label, seed, photons, rows in check_runs:
        every += rows
        by_photons.setdefault(photons, []).extend(rows)
        a = _arrays(rows, model)
        row = {"run": label, "seed": seed, "snr": float(np.median([r["snr"] for r in rows])),
               **_coverages(*a[:4], rules, shift)}
        for name, m in (("aegis", ~a[4]), ("knots", a[4])):
            if m.any() and not m.all():
                row[name] = _coverages(*(v[m] for v in a[:4]), rules, shift)
        out["held_out"].append(row)
    if check_runs:
        pooled = [r for *_, rows in check_runs for r in rows]
        out["pooled"] = _coverages(*_arrays(pooled, model)[:4], rules, shift)
    for ph in sorted(by_photons):
        rows = by_photons[ph]
        out["by_snr"].append({"photons": ph, "snr": float(np.median([r["snr"] for r in rows])),
                              **_spread(*_arrays(rows, model)[:4])})
    a = _arrays(every, model)
    for lo, hi in zip(THETA_BINS[:-1], THETA_BINS[1:]):
        m = (a[1] >= lo) & (a[1] < hi)
        out["by_theta"].append({"lo": lo, "hi": hi, **_spread(*(v[m] for v in a[:4]))})
    for name, m in (("AEGIS", ~a[4]), ("RandomKnots", a[4])):
        if m.any():
            out["by_population"].append({"population": name, **_spread(*(v[m] for v in a[:4]))})
    return out


def markdown(cal, chk=None):
    """``source_systematic.md`` from the JSON files it is written with."""
    from nsmass.inference.systematics import SNR_MARGIN

    seeds = sorted({s for d in cal.values() for s in d["seeds"]})
    md = ["# The source model's systematic error on theta_E", "",
          "Written by `benchmarks/calibrate_source_systematic.py` (do not edit by hand) from the "
          f"`nsmass reproduce realgal` runs of seeds {', '.join(map(str, seeds))}: the intervals are centred on "
          "theta_E + b sigma_stat (sigma_stat the mean of the two statistical errors; b the calibration images' "
          "median of (true - theta_E) / sigma_stat: the source model's pull, nsmass.inference.systematics."
          "calibrate_shift), with per side sigma_total = "
          "hypot(s sigma_stat, f theta_E) for the 68 % interval (1 sigma_total) and 1.96 hypot(s95 sigma_stat, "
          "f95 theta_E) for the 95 % one. For each, the scale makes the pooled images cover their share exactly and "
          "the floor makes the coverage the same in every stratum of S/N as nearly as it can "
          "(nsmass.inference.systematics.calibrate_hybrid); the 95 % factors are held to 1.96 s95 >= s and "
          "1.96 f95 >= f, so that the 95 % interval holds the 68 % one at every sigma_stat / theta_E.", "",
          "| source model | images | S/N | b | s | f | s95 | f95 | 68 % coverage, stat / total | 95 % coverage, stat / "
          "total |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for model, d in cal.items():
        snr = "-" if d.get("snr_range") is None else f"{d['snr_range'][0]:.0f}-{d['snr_range'][1]:.0f}"
        md.append(f"| {model} | {d['n_images']} | {snr} | {d.get('shift', 0.0):+.3f} | {d['scale']:.3f} | "
                  f"{d.get('floor', 0.0):.4f} | "
                  f"{d['scale95']:.3f} | {d.get('floor95', 0.0):.4f} | "
                  f"{d['coverage68_stat']:.0%} / {d['coverage68']:.0%} | {d['coverage95_stat']:.0%} / "
                  f"{d['coverage95']:.0%} |")
    strata = [(m, st) for m, d in cal.items() for st in d.get("strata", [])]
    if strata:
        md += ["", "The calibration's strata, each with the shipped factors:", "",
               "| source model | photons | seeds | images | S/N | 68 % coverage | 95 % coverage |",
               "|---|---|---|---|---|---|---|"]
        md += [f"| {m} | {st['photons']:.3g} | {', '.join(map(str, st['seeds']))} | {st['n']} | {st['snr']:.0f} | "
               f"{st['coverage68']:.0%} | {st['coverage95']:.0%} |" for m, st in strata]
    if chk is None:
        return "\n".join(md) + "\n"
    sc, fl = chk["scale_rule"], chk["floor_rule"]
    md += ["", "## Checked on images the calibration never saw", "",
           "Coverage of the 68 % / 95 % intervals on other seeds' runs: statistical errors alone; with the shipped "
           "factors (about their centre); and, for comparison, calibrated on the same images about the fitted theta_E "
           "(no shift), a scale alone (sigma_total = s sigma_stat, "
           f"s = {sc[0][0]:.3f} / s95 = {sc[1][0]:.3f}: the rule shipped before) and a floor alone added in "
           f"quadrature (sigma_total^2 = sigma_stat^2 + (f theta_E)^2, f = {fl[0][1]:.4f} / f95 = {fl[1][1]:.4f}: "
           "the rule shipped first). Targets 68 +- 5 % and 95 +- 3 %. S/N: the images' total flux over its noise "
           "(the median of the run; nsmass.inference.systematics.image_snr) -- `scan` warns where an image's "
           f"exceeds {SNR_MARGIN:g} x the calibration's largest. Mean pull: the offset from the truth over the "
           "shipped sigma_total (the side towards the truth), averaged over the run (target: |mean| < 0.3).", "",
           "| run | seed | S/N | images | statistical | shipped | mean pull (shipped) | scale alone | floor alone |",
           "|---|---|---|---|---|---|---|---|---|"]

    def cells(c):
        pull = "-" if c.get("shipped_pull") is None else f"{c['shipped_pull']:+.2f}"
        return (f"{c['n']} | {c['stat68']:.0%} / {c['stat95']:.0%} | {c['shipped68']:.0%} / {c['shipped95']:.0%} | "
                f"{pull} | {c['scale68']:.0%} / {c['scale95']:.0%} | {c['floor68']:.0%} / {c['floor95']:.0%}")

    for r in chk["held_out"]:
        md.append(f"| {r['run']} | {r['seed']} | {r['snr']:.0f} | {cells(r)} |")
        for name in ("aegis", "knots"):
            if name in r:
                md.append(f"| ... of which {'AEGIS' if name == 'aegis' else 'RandomKnots'} | | | {cells(r[name])} |")
    if "pooled" in chk:
        md.append(f"| **all held-out runs** | | | {cells(chk['pooled'])} |")
    lf, lc = cal.get("auto", {}).get("lens_flux"), chk.get("lens_flux")
    if lf and lc:
        md += ["", "## The lens's flux", "",
               "The images with a lens light (`--lens-light point`, 3e4 photons): its fitted flux lies low and its "
               "statistical error is too narrow, for the same reason as theta_E's. The factors: the interval about "
               f"flux + b_L err, half-width s_L err (68 %) and 1.96 s95_L err (95 %), a scale alone; b_L = "
               f"{lf['shift']:+.3f}, s_L = {lf['scale']:.3f}, s95_L = {lf['scale95']:.3f} from the {lf['n_images']} "
               "images of every run above that hold one, calibration and held-out runs alike "
               f"(nsmass.inference.systematics.calibrate_flux; there {lf['coverage68_stat']:.0%} / "
               f"{lf['coverage95_stat']:.0%} with the statistical error). "
               + (f"Calibrated on the calibration runs alone ({lc['calibration_only']['n_cal']} images) they cover "
                  f"the held-out runs' {lc['calibration_only']['n']} {lc['calibration_only']['shipped68']:.0%} / "
                  f"{lc['calibration_only']['shipped95']:.0%} (a 68th percentile of "
                  f"{lc['calibration_only']['n_cal']} images is uncertain by "
                  f"+-{100 * (0.68 * 0.32 / lc['calibration_only']['n_cal']) ** 0.5:.0f} % in coverage), so every run "
                  "holds its part. " if lc.get("calibration_only") else "")
               + "Each run is checked against the factors calibrated on all the others (leave one run out; mean "
               "pull in that error about that centre):", "",
               "| run | seed | images with a lens light | statistical | left out of the calibration | mean pull |",
               "|---|---|---|---|---|---|"]
        for r in lc["runs"] + [{"run": "**all runs**", "seed": "", **lc["pooled"]}]:
            md.append(f"| {r['run']} | {r['seed']} | {r['n']} | {r['stat68']:.0%} / {r['stat95']:.0%} | "
                      f"{r['shipped68']:.0%} / {r['shipped95']:.0%} | {r['shipped_pull']:+.2f} |")
    md += ["", "## Why a scale and a floor", "",
           "Over every run above: the 68th percentile of |pull| (the offset from the truth in sigma_stat) and of "
           "the relative offset |theta_E - true| / theta_E, and the median sigma_stat / theta_E. A scale alone on "
           "sigma_stat needs the first to be the same at every S/N; a floor alone, the second. By S/N:", "",
           "| photons | S/N | images | median sigma_stat / theta_E | 68 % of abs pull | 68 % of relative offset |",
           "|---|---|---|---|---|---|"]
    md += [f"| {b['photons']:.3g} | {b['snr']:.0f} | {b['n']} | {b['sigma_rel']:.4f} | {b['pull68']:.2f} | "
           f"{b['rel68']:.3f} |" for b in chk["by_snr"]]
    md += ["", "By fitted theta_E and by population (all S/N together):", "",
           "| fitted theta_E [mas] | images | 68 % of abs pull | 68 % of relative offset |", "|---|---|---|---|"]
    for b in chk["by_theta"]:
        rng = f"< {1e3 * b['hi']:g}" if b["lo"] == 0 else (f">= {1e3 * b['lo']:g}" if b["hi"] >= 1 else
                                                          f"{1e3 * b['lo']:g}-{1e3 * b['hi']:g}")
        md.append(f"| {rng} | {b['n']} | {b['pull68']:.2f} | {b['rel68']:.3f} |")
    md += ["", "| population | images | 68 % of abs pull | 68 % of relative offset |", "|---|---|---|---|"]
    for b in chk["by_population"]:
        md.append(f"| {b['population']} | {b['n']} | {b['pull68']:.2f} | {b['rel68']:.3f} |")
    return "\n".join(md) + "\n"


def main(argv=None):
    from nsmass.inference.systematics import (SYSTEMATIC_FILE, calibrate_flux, calibrate_hybrid, calibrate_shift,
                                              calibrated_centre, coverage, total_errors)
    from nsmass.observation.io import atomic_write_text

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="the calibration runs (grouped into strata by their photons)")
    ap.add_argument("--check", nargs="*", default=[], help="held-out runs to check the factors on")
    a = ap.parse_args(argv)
    cal_runs, seeds, cal_labels, photons = _load_runs(a.runs)
    chk_runs, chk_seeds, chk_labels, chk_photons = _load_runs(a.check) if a.check else ([], [], [], [])
    if set(seeds) & set(chk_seeds):
        raise SystemExit(f"a check run shares a seed with the calibration ({sorted(set(seeds) & set(chk_seeds))})")
    rows = [r for run in cal_runs for r in run]
    out = {}
    for model in CALIBRATED:
        if not any(model in r["fits"] for r in rows):
            continue
        levels = sorted(set(photons))
        strata = [[r for run, ph in zip(cal_runs, photons) if ph == lv for r in run] for lv in levels]
        arrs = [_arrays(st, model)[:4] for st in strata]
        b = calibrate_shift(*(np.concatenate(v) for v in zip(*arrs)))  # the centre first, then the widths about it
        arrs = [(a[0], calibrated_centre(a[1], a[2], a[3], b), a[2], a[3]) for a in arrs]
        s68, f68, c68 = calibrate_hybrid(arrs, 0.68, 1.0)
        s95, f95, c95 = calibrate_hybrid(arrs, 0.95, 1.96, holds=(s68, f68, 1.0))  # the 95 % holds the 68 %
        t, th, em, ep, _ = _arrays(rows, model)
        thc = calibrated_centre(th, em, ep, b)
        out[model] = {"shift": b, "scale": s68, "floor": f68, "scale95": s95, "floor95": f95, "n_images": int(t.size),
                      "seeds": seeds,
                      "coverage68": coverage(t, thc, *total_errors(em, ep, s68, f68, thc), 1.0),
                      "coverage95": coverage(t, thc, *total_errors(em, ep, s95, f95, thc), 1.96),
                      "coverage68_stat": coverage(t, th, em, ep, 1.0), "coverage95_stat": coverage(t, th, em, ep, 1.96),
                      "snr_range": [min(r["snr"] for r in rows), max(r["snr"] for r in rows)],
                      "strata": [{"photons": lv, "seeds": [sd for sd, ph in zip(seeds, photons) if ph == lv],
                                  "n": len(st), "snr": float(np.median([r["snr"] for r in st])),
                                  "coverage68": a68, "coverage95": a95}
                                 for lv, st, a68, a95 in zip(levels, strata, c68, c95)],
                      "written_by": "benchmarks/calibrate_source_systematic.py"}
    flux_check = None
    if "auto" in out:  # the lens light's factors, on every run's images that hold one
        runs = list(zip(cal_labels, seeds, cal_runs)) + list(zip(chk_labels, chk_seeds, chk_runs))
        fl = _fluxes([r for *_, rows in runs for r in rows], "auto")
        if fl[0].size:
            out["auto"]["lens_flux"] = asdict(calibrate_flux(*fl, seeds=[sd for _, sd, _ in runs]))
            flux_check = flux_cross_check(runs, len(cal_runs)) if len(runs) > 1 else None
    atomic_write_text(SYSTEMATIC_FILE, json.dumps(out, indent=2) + "\n")
    chk = None
    if chk_runs and "auto" in out:
        d = out["auto"]
        chk = check(rows, list(zip(chk_labels, chk_seeds, chk_photons, chk_runs)),
                    ((d["scale"], d["floor"]), (d["scale95"], d["floor95"])),
                    every_run=list(zip(photons, cal_runs)), shift=d["shift"])
        if flux_check is not None:
            chk["lens_flux"] = flux_check
        atomic_write_text(CHECK_FILE, json.dumps(chk, indent=2) + "\n")
    elif CHECK_FILE.exists():
        CHECK_FILE.unlink()
    text = markdown(out, chk)
    atomic_write_text(ROOT / "docs" / "reproduction" / "source_systematic.md", text)
    print(text)


if __name__ == "__main__":
    main()
