"""Analytic vs sampled: four ways to the theta_E error of one image, and the mass error.

For one simulated image of a configuration (default: the four Table 1 cases of Tian &
Mao 2012) :func:`compare_case` measures the theta_E uncertainty by

1. **curvature**: ``sqrt(2 / d^2(-2 ln L)/d theta^2)`` of the analytic marginal at its
   best fit (and the Delta(-2 ln L) = 1 crossings);
2. **MC**: the scatter of best fits over noise realisations (the paper's method);
3. **collapsed NUTS**: the coefficients marginalised analytically, theta_E sampled;
4. **full NUTS**: all 484 coefficients sampled with the Laplace mass matrix, Poisson counts;

all with the same Gaussian coefficient prior, the lens position fixed (as in the
paper) and the sky known.  :func:`mass_budget` then samples theta_E together with a
distance prior and splits the mass variance into its theta_E and D_L parts
(``(sigma_M/M)^2 ~ (2 sigma_theta/theta)^2 + (sigma_D/D)^2``, exact to first order).
"""

import time

import numpy as np

from ..model.bayes import LensModelSpec, default_coef_sigma
from ..model.pixels import PixelGrid
from ..model.priors import DistancePrior, LensPrior, StrengthPrior
from ..model.shapelets import ShapeletBasis
from ..model.simulate import SimulationConfig, simulate
from ..observation.exposure import ImageData
from ..units import theta_e_from_mass
from .fit import LensLikelihood
from .montecarlo import CampaignSpec, run_campaign
from .nuts import SamplerConfig, sample_posterior
from .posterior import to_inference_data

__all__ = ["compare_case", "mass_budget", "TABLE1_CASES", "DISTANCE_SCENARIOS", "comparison_markdown",
           "plot_comparison"]

TABLE1_CASES = [
    {"theta_e": 0.005, "lens_pix": (5.5, -2.5)},
    {"theta_e": 0.005, "lens_pix": (2.5, -2.5)},
    {"theta_e": 0.01, "lens_pix": (5.5, -2.5)},
    {"theta_e": 0.01, "lens_pix": (2.5, -2.5)},
]
# a 1.4 Msun neutron star at 160 pc (parallax-quality distance) and at 1.7 kpc (DM distance)
DISTANCE_SCENARIOS = [
    {"name": "160 pc +- 10%", "mass": 1.4, "distance": 160.0, "frac": 0.10, "kind": "gaussian"},
    {"name": "1.7 kpc +- 20%", "mass": 1.4, "distance": 1700.0, "frac": 0.20, "kind": "lognormal"},
]


def _setup(theta_e, lens_pix, grid, basis, photons, seed):
    cfg = SimulationConfig(theta_e=theta_e, lens_pix=tuple(lens_pix), grid=grid, photons=photons)
    obs = simulate(cfg, seed)
    data = ImageData.from_observation(obs)
    sigma = default_coef_sigma(data.image, grid.pixscale)
    return cfg, obs, data, sigma


def _posterior_stats(res, name="theta_e"):
    idata = to_inference_data(res, ppc_draws=0)
    from .diagnostics import summarize

    rows, warns = summarize(idata, [name])
    r = rows[name]
    ef = res.extra_fields()
    return {"mean": r["mean"], "sd": r["sd"], "mcse_mean": r["mcse_mean"], "mcse_sd": r["mcse_sd"],
            "ess_bulk": r["ess_bulk"], "r_hat": r["r_hat"], "divergences": int(ef["diverging"].sum()),
            "grad_evals": int(np.sum(res.grad_evals_warmup) + np.sum(res.grad_evals_sampling)),
            "wall_s": float(sum(res.wall_s.values())), "warnings": warns}


def compare_case(theta_e, lens_pix, *, grid=None, basis=None, photons=3.5e6, seed=1, mc_realizations=100,
                 sampler=None, full=True, progress=False):
    """The four theta_E errors for one simulated image; returns a JSON-able dict."""
    grid = PixelGrid() if grid is None else grid
    basis = ShapeletBasis(0.03, 21) if basis is None else basis
    sampler = SamplerConfig(progress=progress) if sampler is None else sampler
    cfg, obs, data, sigma = _setup(theta_e, lens_pix, grid, basis, photons, seed)
    out = {"theta_e_true": theta_e, "lens_pix": list(lens_pix), "npix": grid.nx, "n_max": basis.n_max,
           "beta": basis.beta, "photons": photons, "seed": seed, "coef_sigma": sigma}
    t0 = time.perf_counter()
    lk = LensLikelihood(data, basis, lens_pix, prior_sigma=sigma, theta_e_max=0.02)
    fit = lk.best_fit(0.2 * theta_e, min(3 * theta_e, 0.0199))
    out["curvature"] = {"theta_e": fit.theta_e, "sigma": fit.sigma_laplace, "err_minus": fit.err_minus,
                        "err_plus": fit.err_plus, "wall_s": time.perf_counter() - t0}
    if mc_realizations:
        t0 = time.perf_counter()
        camp = run_campaign(CampaignSpec(sim=cfg, basis=basis, bracket=(0.3 * theta_e, min(2.5 * theta_e, 0.0199)),
                                         seed=seed + 1000), mc_realizations, progress=progress)
        s = camp.summary()
        out["mc"] = {"median": s["median"], "std": s["std"], "err_minus": s["err_minus"], "err_plus": s["err_plus"],
                     "n": s["n"], "wall_s": time.perf_counter() - t0}
    spec = LensModelSpec(grid, basis, sigma, LensPrior(*lens_pix), StrengthPrior("theta_e", 0.0, 0.02),
                         sky=float(obs.sky))
    counts = np.asarray(obs.raw)
    res = sample_posterior(spec, counts, model="collapsed", config=sampler, variance=np.asarray(obs.variance))
    out["collapsed"] = _posterior_stats(res)
    if full:
        res = sample_posterior(spec, counts, model="full", config=sampler)
        out["full"] = _posterior_stats(res)
    return out


def mass_budget(scenario, *, grid=None, basis=None, photons=3.5e6, lens_pix=(2.5, -2.5), seed=1, sampler=None,
                model="collapsed", progress=False):
    """Mass posterior of a simulated lens with a distance prior; theta_E / D_L shares."""
    grid = PixelGrid() if grid is None else grid
    basis = ShapeletBasis(0.03, 21) if basis is None else basis
    sampler = SamplerConfig(progress=progress) if sampler is None else sampler
    d, frac = scenario["distance"], scenario["frac"]
    theta = float(theta_e_from_mass(scenario["mass"], d))
    cfg, obs, data, sigma = _setup(theta, lens_pix, grid, basis, photons, seed)
    prior = DistancePrior.gaussian(d, frac * d) if scenario["kind"] == "gaussian" else DistancePrior.lognormal(d, frac)
    spec = LensModelSpec(grid, basis, sigma, LensPrior(*lens_pix), StrengthPrior("theta_e", 0.0, 0.02), prior,
                         sky=float(obs.sky))
    res = sample_posterior(spec, np.asarray(obs.raw), model=model, config=sampler,
                           variance=np.asarray(obs.variance) if model == "collapsed" else None)
    s = res.samples(group_by_chain=False)
    m, t, dist = s["mass"], s["theta_e"], s["distance"]
    rel_m = float(np.std(m) / np.mean(m))
    rel_t2 = float(2 * np.std(t) / np.mean(t))
    rel_d = float(np.std(dist) / np.mean(dist))
    lnm = np.log(m)
    # exact split of Var(ln M) = Var(2 ln theta) + Var(ln D) (theta and D are independent a posteriori)
    v_t, v_d = float(np.var(2 * np.log(t))), float(np.var(np.log(dist)))
    return {"scenario": scenario["name"], "mass_true": scenario["mass"], "theta_e_true": theta, "model": model,
            "mass_mean": float(np.mean(m)), "mass_median": float(np.median(m)),
            "mass_p16_p84": [float(v) for v in np.percentile(m, [16, 84])], "mass_rel_sd": rel_m,
            "theta_rel_sd_x2": rel_t2, "distance_rel_sd": rel_d, "var_lnM": float(np.var(lnm)),
            "var_2ln_theta": v_t, "var_ln_distance": v_d,
            "share_theta": v_t / (v_t + v_d), "share_distance": v_d / (v_t + v_d),
            "wall_s": float(sum(res.wall_s.values()))}


def comparison_markdown(cases, budgets=()):
    lines = ["| theta_E [\"] | lens [pix] | curvature sigma | MC std (N) | collapsed NUTS mean +- sd | full NUTS "
             "mean +- sd | full/collapsed sd | R-hat (c/f) | divergences (c/f) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for c in cases:
        mc = c.get("mc")
        co, fu = c["collapsed"], c.get("full")
        mc_s = f"{mc['std']:.6f} ({mc['n']})" if mc else "-"
        fu_s = f"{fu['mean']:.6f} +- {fu['sd']:.6f}" if fu else "-"
        ratio = f"{fu['sd'] / co['sd']:.3f}" if fu else "-"
        rh = f"{co['r_hat']:.3f} / {fu['r_hat']:.3f}" if fu else f"{co['r_hat']:.3f}"
        dv = f"{co['divergences']} / {fu['divergences']}" if fu else f"{co['divergences']}"
        lines.append(f"| {c['theta_e_true']} | ({c['lens_pix'][0]}, {c['lens_pix'][1]}) | "
                     f"{c['curvature']['sigma']:.6f} | {mc_s} | {co['mean']:.6f} +- {co['sd']:.6f} | {fu_s} | "
                     f"{ratio} | {rh} | {dv} |")
    if budgets:
        lines += ["", "| scenario | model | M mean [Msun] | 16-84 percentile interval | sigma_M/M | 2 sigma_theta/theta | "
                  "sigma_D/D | share of Var(ln M) from theta_E / D_L |", "|---|---|---|---|---|---|---|---|"]
        for b in budgets:
            lines.append(f"| {b['scenario']} (true {b['mass_true']} Msun, theta_E {b['theta_e_true']:.4f}\") | "
                         f"{b['model']} | {b['mass_mean']:.3f} | {b['mass_p16_p84'][0]:.3f}-{b['mass_p16_p84'][1]:.3f} | "
                         f"{b['mass_rel_sd']:.3f} | {b['theta_rel_sd_x2']:.3f} | {b['distance_rel_sd']:.3f} | "
                         f"{b['share_theta']:.0%} / {b['share_distance']:.0%} |")
    return "\n".join(lines)


def plot_comparison(cases, path):
    """theta_E error per case from the four methods (one panel)."""
    from ..plots import _plt, _save

    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    labels = [f"{c['theta_e_true']}\"\n({c['lens_pix'][0]}, {c['lens_pix'][1]})" for c in cases]
    x = np.arange(len(cases))
    series = [("curvature", [c["curvature"]["sigma"] for c in cases], None),
              ("MC scatter", [c["mc"]["std"] if c.get("mc") else np.nan for c in cases],
               [c["mc"]["std"] / np.sqrt(2 * (c["mc"]["n"] - 1)) if c.get("mc") else np.nan for c in cases]),
              ("collapsed NUTS", [c["collapsed"]["sd"] for c in cases], [c["collapsed"]["mcse_sd"] for c in cases]),
              ("full NUTS", [c["full"]["sd"] if c.get("full") else np.nan for c in cases],
               [c["full"]["mcse_sd"] if c.get("full") else np.nan for c in cases])]
    for k, (name, vals, errs) in enumerate(series):
        ax.errorbar(x + (k - 1.5) * 0.12, vals, yerr=errs, fmt="os^D"[k], label=name, capsize=3)
    ax.set_xticks(x, labels)
    ax.set_ylabel("theta_E error [arcsec]")
    ax.set_xlabel("case: theta_E, lens offset [pixels]")
    ax.legend()
    ax.set_title("theta_E error: analytic vs sampled (one image per case)")
    _save(fig, path)
