"""Reproduction of Tian & Mao (2012) Sect. 3: Fig. 1, Fig. 2 and Table 1.

Nothing here is tuned to the paper: the set-up is the paper's text (71x71 pixels of
0.004", 3.5e6 galaxy photons, sky 12.5x, de Vaucouleurs R_e = 1" with a 2-pixel core,
square shapelets n_max = 21, beta = 0.03", sigma^2 = raw counts), and the errors are what
the Monte Carlo gives.
"""

from pathlib import Path

import numpy as np

from ..inference.fit import LensLikelihood
from ..inference.montecarlo import CampaignSpec, run_campaign
from ..inference.rules import at_bracket_edge
from ..model.pixels import PixelGrid
from ..model.shapelets import ShapeletBasis
from ..model.simulate import SimulationConfig, simulate
from ..observation.exposure import ImageData
from ..observation.io import atomic_write_text, write_json
from ..plots import plot_chi2_curve, plot_lensed_image, plot_mc_histogram
from ..survey.exptime import box_fraction

__all__ = ["TABLE1", "run_table1", "figure_case", "table1_markdown"]

# theta_E [arcsec], lens (pixels), paper's distance (theta_E units), paper's errors (-, +)
TABLE1 = [
    {"theta_e": 0.005, "lens_pix": (5.5, -2.5), "distance": 4.8, "paper_err": (0.0003, 0.0004)},
    {"theta_e": 0.005, "lens_pix": (2.5, -2.5), "distance": 2.8, "paper_err": (0.0002, 0.0003)},
    {"theta_e": 0.01, "lens_pix": (5.5, -2.5), "distance": 2.4, "paper_err": (0.0002, 0.0002)},
    {"theta_e": 0.01, "lens_pix": (2.5, -2.5), "distance": 1.4, "paper_err": (0.00015, 0.00015)},
]

PAPER_BASIS = ShapeletBasis(0.03, 21, "square")
# ``--quick``: the same pipeline on a 31x31 field with 81 shapelets, to check an installation
# in seconds; its numbers are not the paper's
QUICK = {"grid": PixelGrid(31, 31, 0.004), "basis": ShapeletBasis(0.02, 8, "square")}


def case_spec(case, seed=0, variance="data", method="fast", sim_kwargs=None, bracket_factor=(0.5, 1.5),
              basis=PAPER_BASIS):
    sim = SimulationConfig(theta_e=case["theta_e"], lens_pix=tuple(case["lens_pix"]), **(sim_kwargs or {}))
    lo, hi = (f * case["theta_e"] for f in bracket_factor)
    return CampaignSpec(sim=sim, basis=basis, bracket=(lo, hi), variance=variance, method=method, seed=seed)


def figure_case(out, seed=1, theta_e=0.005, lens_pix=(2.5, -2.5), n_scan=61, grid=None, basis=PAPER_BASIS):
    """Fig. 1 and Fig. 2 for one simulated image; returns the fit summary."""
    out = Path(out)
    cfg = SimulationConfig(theta_e=theta_e, lens_pix=lens_pix, **({"grid": grid} if grid is not None else {}))
    obs = simulate(cfg, seed)
    data = ImageData.from_observation(obs)
    lk = LensLikelihood(data, basis, lens_pix, theta_e_max=2 * theta_e)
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


def run_table1(out, n=300, seed=0, method="fast", batch=8, progress=True, variance="data", quick=False, cases=None):
    """The Table 1 cases (checkpointed under ``out/checkpoints``), Fig. 1-2,
    ``table1.md`` and ``table1.json``.  ``quick``: the :data:`QUICK` set-up; ``cases``:
    the rows to run, 0-based (default: all four)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    basis = QUICK["basis"] if quick else PAPER_BASIS
    sim_kwargs = {"grid": QUICK["grid"]} if quick else None
    rows = []
    cases = range(len(TABLE1)) if cases is None else sorted(set(int(k) for k in cases))
    for k in cases:
        case = TABLE1[k]
        spec = case_spec(case, seed=seed, variance=variance, method=method, sim_kwargs=sim_kwargs, basis=basis)
        res = run_campaign(spec, n, checkpoint=out / "checkpoints" / f"case{k + 1}.npz", batch=batch,
                           progress=progress, desc=f"Table 1 case {k + 1} of 1-4")
        s = res.summary()
        h = res.curvature
        sig = np.sqrt(2.0 / h[h > 0])
        lo, hi = spec.bracket
        at_edge = int(np.sum(at_bracket_edge(res.best, lo, hi)))
        rows.append({**case, "case": k + 1, "lens_pix": list(case["lens_pix"]),
                     "paper_err": list(case["paper_err"]), **s,
                     "sigma_curv": float(np.median(sig)), "at_bracket_edge": at_edge, "bracket": [lo, hi],
                     "best": res.best.tolist()})
        plot_mc_histogram(res.best, case["theta_e"], out / f"mc_case{k + 1}.png",
                          title=f"case {k + 1}: θ_E={case['theta_e']}\", lens {case['lens_pix']}")
    fit = figure_case(out, grid=sim_kwargs and sim_kwargs["grid"], basis=basis)
    md = "# Tian & Mao (2012) Table 1: paper vs nsmass\n\n"
    if quick:
        md += ("**QUICK set-up (31×31 pixels, n_max = 8, β = 0.02″): a check of the pipeline, not the paper's "
               "numbers.**\n\n")
    md += table1_markdown(rows)
    md += (
        f"\n{n} Poisson realisations per case (seed {seed}), σ² = raw counts, square shapelets "
        f"n_max={basis.n_max}, β={basis.beta}″, method={method}. Fig. 1 case (seed 1): best θ_E = {fit.theta_e:.5f}″ "
        f"(−{fit.err_minus:.5f} / +{fit.err_plus:.5f}), residual χ² = {fit.chi2:.0f}, "
        f"−2lnL = {fit.neg2lnl:.0f}, dof = {fit.dof}, reduced residual χ² = {fit.reduced_chi2:.3f}.\n"
    )
    atomic_write_text(out / "table1.md", md)
    write_json(out / "table1.json", {"cases": rows, "fig1_fit": fit.to_dict(), "n": n, "seed": seed, "quick": quick})
    return rows, fit


def run_readings(out, n=100, seed=0, progress=True):
    """MC errors of the Fig. 1 case (theta_E = 0.005", lens (2.5, -2.5)) under the
    plausible readings of the paper's text, and the chi^2 of one realisation under the
    readings of 'minimum chi^2 = 6873, reduced 1.5'."""
    from ..inference.montecarlo import CampaignSpec
    from ..model.simulate import SourceProfile

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    case = TABLE1[1]
    base_sim = SimulationConfig(theta_e=case["theta_e"], lens_pix=case["lens_pix"])
    f_box = box_fraction(base_sim.grid.field[0], base_sim.source)
    bracket = (0.5 * case["theta_e"], 1.5 * case["theta_e"])
    readings = [
        ("baseline: realisations ~ Poisson(model + sky), sigma^2 = raw counts, 3.5e6 photons in the box", {}, {}),
        ("sigma^2 = expected counts (model + sky) instead of raw counts", {}, {"variance": "model"}),
        (f"3.5e6 = the whole galaxy's photons (box holds {f_box:.3f} of them), sky 12.5x the box's galaxy light",
         {"photons": 3.5e6 * f_box}, {}),
        ("simulated with 5x5 pixel supersampling, fitted point-sampled", {"supersample": 5}, {}),
        ("core radius 1 pixel (R_c = 0.004\") instead of 2", {"source": SourceProfile(r_c=0.004)}, {}),
        ("minimise the residual chi^2 only (no ln det C^-1 term)", {}, {"objective": "profile"}),
        ("minimise chi^2 - ln det C^-1 (the printed sign of eq. 6)", {}, {"objective": "printed_sign"}),
        ("realisations resampled around one observed image: Poisson(its raw counts)", {}, {"around": "observed"}),
    ]
    rows = []
    for k, (label, sim_kw, spec_kw) in enumerate(readings):
        sim = SimulationConfig(theta_e=case["theta_e"], lens_pix=case["lens_pix"], **sim_kw)
        spec = CampaignSpec(sim=sim, basis=PAPER_BASIS, bracket=bracket, seed=seed, **spec_kw)
        res = run_campaign(spec, n, checkpoint=out / "checkpoints" / f"reading{k}.npz", progress=progress,
                           desc=f"reading {k + 1}/{len(readings)}")
        s = res.summary()
        lo, hi = bracket
        edge = int(np.sum(at_bracket_edge(res.best, lo, hi)))
        rows.append({"reading": label, **s, "at_bracket_edge": edge})
    chi2_rows = _chi2_readings()
    md = ["# Readings of Tian & Mao (2012) Sect. 3 (Fig. 1 case: θ_E = 0.005″, lens (2.5, −2.5))\n",
          f"{n} realisations each, seed {seed}; paper: +0.0003 / −0.0002″.\n",
          "| reading | median (″) | −/+ (″) | std (″) | fits at bracket edge |", "|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['reading']} | {r['median']:.5f} | −{r['err_minus']:.5f} / +{r['err_plus']:.5f} | "
                  f"{r['std']:.5f} | {r['at_bracket_edge']} |")
    md += ["", "## χ² of one realisation (seed 1) at its best fit; paper: minimum χ² = 6873, reduced 1.5 (dof 4556)\n",
           "| reading | residual χ² | χ²/dof | −2lnL (β, arcsec units) |", "|---|---|---|---|"]
    for r in chi2_rows:
        md.append(f"| {r['reading']} | {r['chi2']:.0f} | {r['chi2'] / r['dof']:.3f} | {r['neg2lnl']:.0f} |")
    atomic_write_text(out / "readings.md", "\n".join(md) + "\n")
    write_json(out / "readings.json", {"mc": rows, "chi2": chi2_rows, "box_fraction": f_box, "n": n, "seed": seed})
    return rows, chi2_rows


def _chi2_readings():
    from ..inference.fit import LensLikelihood as LL
    from ..model.simulate import mean_counts

    case = TABLE1[1]
    cfg = SimulationConfig(theta_e=case["theta_e"], lens_pix=case["lens_pix"])
    obs = simulate(cfg, 1)
    raw = np.asarray(obs["raw"])
    sky = cfg.sky_per_pixel
    mu = np.asarray(mean_counts(cfg))
    ps = cfg.grid.pixscale
    variants = [
        ("σ² = raw counts (the paper's text)", raw - sky, raw),
        ("σ² = expected counts", raw - sky, mu + sky),
        ("σ² = sky-subtracted counts |d| (galaxy light only)", raw - sky, np.maximum(np.abs(raw - sky), 1.0)),
        ("σ² = raw counts, sky not subtracted before the fit", raw, raw),
        ("σ² = raw counts / 1.5 (variance underestimated by 1.5)", raw - sky, raw / 1.5),
    ]
    rows = []
    for label, img, var in variants:
        lk = LL(ImageData(img, var, ps), PAPER_BASIS, cfg.lens_pix, theta_e_max=0.0075)
        try:
            r = lk.best_fit(0.0025, 0.0075, n_grid=8)
            rows.append({"reading": label, "chi2": r.chi2, "dof": r.dof, "neg2lnl": r.neg2lnl, "theta_e": r.theta_e})
        except ArithmeticError as exc:  # pragma: no cover - reported, not hidden
            rows.append({"reading": label + f" (failed: {exc})", "chi2": float("nan"), "dof": lk.dof,
                         "neg2lnl": float("nan"), "theta_e": float("nan")})
    return rows
