"""Reproduction of Tian & Mao (2012) Sect. 3: Fig. 1, Fig. 2 and Table 1.

Nothing here is tuned to the paper: the set-up is the paper's text (71x71 pixels of
0.004", 3.5e6 galaxy photons, sky 12.5x, de Vaucouleurs R_e = 1" with a 2-pixel core,
square shapelets n_max = 21, beta = 0.03", sigma^2 = raw counts), and the errors are what
the Monte Carlo gives.
"""

import json
from pathlib import Path

import numpy as np

from .data import ImageData
from .inference.fit import LensLikelihood
from .inference.montecarlo import CampaignSpec, run_campaign
from .io import atomic_write_text, write_json
from .model.shapelets import ShapeletBasis
from .model.simulate import SimulationConfig, simulate
from .plots import plot_chi2_curve, plot_lensed_image, plot_mc_histogram

__all__ = ["TABLE1", "run_table1", "figure_case", "table1_markdown"]

# theta_E [arcsec], lens (pixels), paper's distance (theta_E units), paper's errors (-, +)
TABLE1 = [
    {"theta_e": 0.005, "lens_pix": (5.5, -2.5), "distance": 4.8, "paper_err": (0.0003, 0.0004)},
    {"theta_e": 0.005, "lens_pix": (2.5, -2.5), "distance": 2.8, "paper_err": (0.0002, 0.0003)},
    {"theta_e": 0.01, "lens_pix": (5.5, -2.5), "distance": 2.4, "paper_err": (0.0002, 0.0002)},
    {"theta_e": 0.01, "lens_pix": (2.5, -2.5), "distance": 1.4, "paper_err": (0.00015, 0.00015)},
]

PAPER_BASIS = ShapeletBasis(0.03, 21, "square")


def case_spec(case, seed=0, variance="data", method="fast", sim_kwargs=None, bracket_factor=(0.5, 1.5)):
    sim = SimulationConfig(theta_e=case["theta_e"], lens_pix=tuple(case["lens_pix"]), **(sim_kwargs or {}))
    lo, hi = (f * case["theta_e"] for f in bracket_factor)
    return CampaignSpec(sim=sim, basis=PAPER_BASIS, bracket=(lo, hi), variance=variance, method=method, seed=seed)


def figure_case(out, seed=1, theta_e=0.005, lens_pix=(2.5, -2.5), n_scan=61):
    """Fig. 1 and Fig. 2 for one simulated image; returns the fit summary."""
    out = Path(out)
    cfg = SimulationConfig(theta_e=theta_e, lens_pix=lens_pix)
    obs = simulate(cfg, seed)
    data = ImageData.from_observation(obs)
    lk = LensLikelihood(data, PAPER_BASIS, lens_pix, theta_e_max=2 * theta_e)
    thetas = np.linspace(0.2 * theta_e, 2 * theta_e, n_scan)
    neg2lnl, chi2 = lk.scan(thetas)
    best = lk.best_fit(0.2 * theta_e, 2 * theta_e)
    plot_lensed_image(obs["image"], cfg.grid, lens_pix, theta_e, out / "fig1_lensed_image.png")
    plot_chi2_curve(thetas, neg2lnl, chi2, lk.dof, out / "fig2_chi2.png", theta_true=theta_e, best=best.theta_e)
    return best


def table1_markdown(rows):
    head = (
        "| θ_E (″) | lens (pix) | distance (θ_E) | paper 1σ (″) | nsmass median (″) | nsmass −/+ (″) | "
        "nsmass std (″) | median curvature σ (″) | paper / nsmass |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in rows:
        pm, pp = r["paper_err"]
        paper = f"±{pp:.5f}" if pm == pp else f"+{pp:.4f} / −{pm:.4f}"
        ratio = 0.5 * (pm + pp) / (0.5 * (r["err_minus"] + r["err_plus"]))
        lines.append(
            f"| {r['theta_e']:g} | ({r['lens_pix'][0]:g}, {r['lens_pix'][1]:g}) | {r['distance']:.1f} | {paper} | "
            f"{r['median']:.5f} | −{r['err_minus']:.5f} / +{r['err_plus']:.5f} | {r['std']:.5f} | "
            f"{r['sigma_curv']:.5f} | {ratio:.2f} |"
        )
    return head + "\n".join(lines) + "\n"


def run_table1(out, n=300, seed=0, method="fast", batch=8, progress=True, variance="data"):
    """All four Table 1 cases (checkpointed under ``out/checkpoints``), Fig. 1-2,
    ``table1.md`` and ``table1.json``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for k, case in enumerate(TABLE1):
        spec = case_spec(case, seed=seed, variance=variance, method=method)
        res = run_campaign(spec, n, checkpoint=out / "checkpoints" / f"case{k + 1}.npz", batch=batch,
                           progress=progress, desc=f"Table 1 case {k + 1}/4")
        s = res.summary()
        h = res.curvature
        sig = np.sqrt(2.0 / h[h > 0])
        lo, hi = spec.bracket
        at_edge = int(np.sum((res.best <= lo * 1.0001) | (res.best >= hi * 0.9999)))
        rows.append({**case, "lens_pix": list(case["lens_pix"]), "paper_err": list(case["paper_err"]), **s,
                     "sigma_curv": float(np.median(sig)), "at_bracket_edge": at_edge, "bracket": [lo, hi],
                     "best": res.best.tolist()})
        plot_mc_histogram(res.best, case["theta_e"], out / f"mc_case{k + 1}.png",
                          title=f"case {k + 1}: θ_E={case['theta_e']}\", lens {case['lens_pix']}")
    fit = figure_case(out)
    md = "# Tian & Mao (2012) Table 1: paper vs nsmass\n\n" + table1_markdown(rows)
    md += (
        f"\n{n} Poisson realisations per case (seed {seed}), σ² = raw counts, square shapelets n_max=21, "
        f"β=0.03″, method={method}. Fig. 1 case (seed 1): best θ_E = {fit.theta_e:.5f}″ "
        f"(−{fit.err_minus:.5f} / +{fit.err_plus:.5f}), residual χ² = {fit.chi2:.0f}, "
        f"−2lnL = {fit.neg2lnl:.0f}, dof = {fit.dof}, reduced residual χ² = {fit.reduced_chi2:.3f}.\n"
    )
    atomic_write_text(out / "table1.md", md)
    write_json(out / "table1.json", {"cases": rows, "fig1_fit": fit.to_dict(), "n": n, "seed": seed})
    return rows, fit
