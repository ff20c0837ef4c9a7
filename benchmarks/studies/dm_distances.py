"""Study: how far a DM distance is from the truth -- the width of nsmass's log-normal DM priors.

Run (~30 s; needs ../shared and mwprop):

    .venv/bin/python benchmarks/studies/dm_distances.py

Every pulsar of the ATNF catalogue copy in ``../shared`` (psrcat 1.59) with a parallax of at
least ``MIN_SNR`` sigma and a DM: its NE2025 distance (mwprop, :func:`nsmass.observation.distance.
ne2025_distance_pc`) and the catalogue's YMW16 ``DIST_DM`` against ``1/PX``.  Reported:
the median, the rms and the robust (1.4826 MAD) width of ``r = ln(D_DM PX)``, the rms with
the parallaxes' own ``(sigma_PX/PX)^2`` taken out, and the 68/95 % points of ``|r|``.
``nsmass.observation.distance.NE2025_SIGMA_LN`` and ``YMW16_SIGMA_LN`` are the rms from this run,
written to ``benchmarks/results/dm_distances.json``.  NE2025 was fitted to most of these
parallaxes, so its number is in-sample.
"""
import math
import sys
import time
from pathlib import Path

import numpy as np

from nsmass.observation.distance import ne2025_distance_pc
from nsmass.errors import InputError
from nsmass.observation.psrcat import read_psrcat

MIN_SNR = 5.0
HERE = Path(__file__).resolve().parents[1]
DB = HERE.parent.parent / "shared" / "data" / "psrcat" / "psrcat-1.59.db"


def widths(r, frac_px):
    r = np.asarray(r)
    q68, q95 = np.quantile(np.abs(r), [0.68, 0.95])
    return {"n": int(r.size), "median": float(np.median(r)), "rms": float(np.sqrt(np.mean(r * r))),
            "robust_sd": float(1.4826 * np.median(np.abs(r - np.median(r)))),
            "rms_without_parallax_errors": float(np.sqrt(max(np.mean(r * r) - np.mean(np.square(frac_px)), 0.0))),
            "abs_q68": float(q68), "abs_q95": float(q95), "max_abs": float(np.abs(r).max())}


def main(out=HERE / "results" / "dm_distances.json"):
    from astropy.coordinates import SkyCoord
    import astropy.units as u

    if not DB.exists():
        sys.exit(f"the catalogue copy {DB} is absent")
    t = read_psrcat(DB, ["PSRJ", "RAJ", "DECJ", "PX", "DM", "DIST_DM"])
    px, pxe = np.asarray(t["PX"], float), np.asarray(t["PX_ERR"], float)
    dm, ymw = np.asarray(t["DM"], float), np.asarray(t["DIST_DM"], float)
    sel = np.flatnonzero(np.isfinite(px) & (pxe > 0) & (px / pxe >= MIN_SNR) & np.isfinite(dm) & (dm > 0))
    t0 = time.time()
    rows, lower_limits = [], []
    for i in sel:
        c = SkyCoord(str(t["RAJ"][i]), str(t["DECJ"][i]), unit=(u.hourangle, u.deg))
        try:
            d = ne2025_distance_pc(float(c.ra.deg), float(c.dec.deg), float(dm[i]))
        except InputError:
            lower_limits.append(str(t["PSRJ"][i]))
            continue
        rows.append({"psrj": str(t["PSRJ"][i]), "px_mas": float(px[i]), "px_err_mas": float(pxe[i]),
                     "dm": float(dm[i]), "ne2025_pc": d, "ymw16_pc": 1000.0 * float(ymw[i])})
        print(f"{rows[-1]['psrj']:12s} PX {px[i]:7.3f} +- {pxe[i]:.3f} mas  1/PX {1000 / px[i]:7.0f} pc  "
              f"NE2025 {d:7.0f}  YMW16 {1000 * ymw[i]:7.0f}", file=sys.stderr)
    frac = [r["px_err_mas"] / r["px_mas"] for r in rows]
    res = {"catalogue": DB.name, "min_parallax_snr": MIN_SNR, "n_selected": int(sel.size),
           "ne2025_lower_limits": lower_limits,
           "ne2025": widths([math.log(r["ne2025_pc"] * r["px_mas"] / 1000.0) for r in rows], frac),
           "ymw16": widths([math.log(r["ymw16_pc"] * r["px_mas"] / 1000.0) for r in rows], frac),
           "seconds": round(time.time() - t0, 1), "rows": rows}
    sys.path.insert(0, str(HERE))
    from _results import write_results

    write_results(out, res, markdown)
    for m in ("ne2025", "ymw16"):
        w = res[m]
        print(f"{m}: n = {w['n']}, median {w['median']:+.3f}, rms {w['rms']:.3f} "
              f"({w['rms_without_parallax_errors']:.3f} without the parallax errors), robust sd {w['robust_sd']:.3f}, "
              f"|r| 68/95 % {w['abs_q68']:.3f}/{w['abs_q95']:.3f}")
    print(f"wrote {out}")


def markdown(res):
    """``dm_distances.md``: one run's ``dm_distances.json``."""
    md = ["# DM distances against parallaxes", "",
          f"Written by `benchmarks/studies/dm_distances.py` (do not edit by hand) from `dm_distances.json`: the "
          f"{res['n_selected']} pulsars of {res['catalogue']} with a parallax at >= {res['min_parallax_snr']:g} sigma and a "
          "DM; r = ln(D_DM x PX), the log-ratio of each DM distance to the parallax distance."
          + (f" NE2025 gives only a lower limit for {', '.join(res['ne2025_lower_limits'])}."
             if res["ne2025_lower_limits"] else ""), "",
          "| model | n | median r | rms r | rms without the parallax errors | robust sd | 68 % of abs r | 95 % of abs r "
          "| largest abs r |", "|---|---|---|---|---|---|---|---|---|"]
    for key, name in (("ne2025", "NE2025 (`mwprop`; in-sample: fitted to most of these parallaxes)"), ("ymw16", "YMW16 (the catalogue's DIST_DM)")):
        w = res[key]
        md.append(f"| {name} | {w['n']} | {w['median']:+.3f} | {w['rms']:.3f} | {w['rms_without_parallax_errors']:.3f} | "
                  f"{w['robust_sd']:.3f} | {w['abs_q68']:.3f} | {w['abs_q95']:.3f} | {w['max_abs']:.3f} |")
    return "\n".join(md) + "\n"


if __name__ == "__main__":
    main()
