"""What users look at after a grid: a tidy table (one row per configuration) and a map of
the precision against theta_E and the impact parameter, one panel per PSF / photons / sky,
with the 10 % contour."""

import csv
import io
import math

import numpy as np

from ..inference.montecarlo import summarise
from ..inference.rules import at_bracket_edge, bias_check

__all__ = ["grid_table", "write_table", "plot_map", "TABLE_COLUMNS", "TARGET"]

TARGET = 0.10  # the precision users ask about: sigma/theta (or sigma_M/M) = 10 %
TABLE_COLUMNS = ("config", "theta_e", "lens_x", "lens_y", "impact_arcsec", "psf", "photons", "sky_ratio", "beta",
                 "nmax", "n",
                 "median", "std", "sigma_rel", "bias", "bias_rel", "bias_se", "sigma_curv", "at_bracket_edge",
                 "mass_rel")


def grid_table(grid, store):
    """One row per configuration from the stored realisations (the first ``realizations``)."""
    rows = []
    ps = grid.image["pixscale"]
    for p in grid.points():
        spec = grid.campaign(p)
        digest = spec.digest()
        idx, best, _, h = store.read(digest, grid.realizations)
        row = {"config": digest, "theta_e": p.theta_e, "lens_x": p.lens_pix[0], "lens_y": p.lens_pix[1],
               "impact_arcsec": math.hypot(*p.lens_pix) * ps, "psf": p.psf, "photons": p.photons,
               "sky_ratio": p.sky_ratio, "beta": p.beta, "nmax": p.nmax, "n": int(idx.size)}
        if idx.size == 0:
            rows.append({**row, **{k: float("nan") for k in TABLE_COLUMNS if k not in row}})
            continue
        s = summarise(best)
        lo, hi = spec.bracket
        b = bias_check(best, p.theta_e)
        sig_rel = s["scatter"] / p.theta_e  # the one sigma/theta of nsmass.inference.rules
        row.update({"median": s["median"], "std": s["std"], "sigma_rel": sig_rel, "bias": b["bias"],
                    "bias_rel": b["bias"] / p.theta_e, "bias_se": b["bias_se"],
                    "sigma_curv": float(np.median(np.sqrt(2.0 / h[h > 0]))) if np.any(h > 0) else float("nan"),
                    "at_bracket_edge": int(np.sum(at_bracket_edge(best, lo, hi))),
                    # M ~ theta_E^2 D: sigma_M/M = (2 sigma_theta/theta) (+) sigma_D/D
                    "mass_rel": (math.hypot(2 * sig_rel, grid.distance_rel_err)
                                 if grid.distance_rel_err is not None else float("nan"))})
        rows.append(row)
    return rows


def write_table(rows, path):
    """The tidy table as CSV (atomic)."""
    from ..observation.io import atomic_write_text

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(TABLE_COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if isinstance(r[k], float) and not math.isfinite(r[k]) else r[k]) for k in TABLE_COLUMNS})
    atomic_write_text(path, buf.getvalue())


def plot_map(rows, path, quantity="sigma_rel"):
    """sigma_theta/theta_E (or ``mass_rel``) against theta_E (x) and impact parameter (y),
    one panel per (PSF, photons, sky ratio, basis), cells labelled, the 10 % contour drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    def panel(r):
        return r["psf"], r["photons"], r["sky_ratio"], r["beta"], r["nmax"]

    panels = list(dict.fromkeys(panel(r) for r in rows))
    thetas = sorted({r["theta_e"] for r in rows})
    impacts = sorted({round(r["impact_arcsec"], 12) for r in rows})
    vals = np.array([r[quantity] for r in rows], float)
    good = vals[np.isfinite(vals) & (vals > 0)]
    norm = LogNorm(vmin=good.min(), vmax=max(good.max(), good.min() * 1.01)) if good.size else None
    ncol = min(3, len(panels))
    nrow = -(-len(panels) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.6 * nrow), squeeze=False, layout="constrained")
    im = None
    for ax, key in zip(axes.ravel(), panels):
        z = np.full((len(impacts), len(thetas)), np.nan)
        for r in rows:
            if panel(r) == key:
                z[impacts.index(round(r["impact_arcsec"], 12)), thetas.index(r["theta_e"])] = r[quantity]
        im = ax.pcolormesh(np.arange(len(thetas) + 1) - 0.5, np.arange(len(impacts) + 1) - 0.5, z, norm=norm,
                           cmap="viridis_r")
        for (i, j), v in np.ndenumerate(z):
            if np.isfinite(v):
                ax.text(j, i, f"{100 * v:.1f}%", ha="center", va="center", fontsize=7,
                        color="w" if norm is not None and norm(v) > 0.6 else "k")
        if len(thetas) > 1 and len(impacts) > 1 and np.all(np.isfinite(z)):
            ax.contour(np.arange(len(thetas)), np.arange(len(impacts)), z, levels=[TARGET], colors="r")
        ax.set_xticks(range(len(thetas)))
        ax.set_xticklabels([f"{1e3 * t:g}" for t in thetas])
        ax.set_yticks(range(len(impacts)))
        ax.set_yticklabels([f"{1e3 * b:.1f}" for b in impacts])
        ax.set_xlabel("θ_E (mas)")
        ax.set_ylabel("impact parameter (mas)")
        ax.set_title(f"PSF {key[0]}, {key[1]:.3g} photons, sky ×{key[2]:g}, β {1e3 * key[3]:g} mas, n_max {key[4]}",
                     fontsize=8)
    for ax in axes.ravel()[len(panels):]:
        ax.axis("off")
    if im is not None and norm is not None:
        fig.colorbar(im, ax=axes.ravel().tolist(),
                     label=("σ_M/M" if quantity == "mass_rel" else "σ_θ/θ_E") + f" (red: {100 * TARGET:g} %)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
