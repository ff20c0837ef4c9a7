"""Write the notebooks in notebooks/ (stored without outputs; CI executes them)."""

from pathlib import Path

import nbformat as nbf

HERE = Path(__file__).resolve().parents[1] / "notebooks"


def quickstart():
    nb = nbf.v4.new_notebook()
    md, code = nbf.v4.new_markdown_cell, nbf.v4.new_code_cell
    nb.cells = [
        md("# nsmass quickstart: weigh a lens from one image\n\n"
           "Simulate the Tian & Mao (2012) Fig. 1 configuration, fit the Einstein radius with the shapelet "
           "coefficients marginalised analytically, and turn it into a mass. Settings are the paper's except "
           "where `SMALL` shrinks them so that CI runs this notebook in seconds."),
        code("import os\nimport jax\nimport nsmass\nnsmass.enable_x64()  # likelihood work needs float64\n"
             "nsmass.enable_compilation_cache()  # compiled programs kept on disk: a rerun does not recompile\n"
             "import numpy as np\nimport matplotlib\nmatplotlib.use('Agg')\nimport matplotlib.pyplot as plt\n"
             "from nsmass.model import PixelGrid, ShapeletBasis\n"
             "from nsmass.model.simulate import SimulationConfig, simulate\n"
             "from nsmass.observation.exposure import ImageData\nfrom nsmass.inference.fit import LensLikelihood\n"
             "from nsmass.units import mass_from_theta_e\n"
             "SMALL = os.environ.get('NSMASS_NOTEBOOK_FULL') is None"),
        md("## Simulate\nOffsets are in pixels from the central pixel: x along FITS axis 1 (columns), "
           "y along axis 2 (rows)."),
        code("npix, nmax, beta = (31, 8, 0.02) if SMALL else (71, 21, 0.03)  # beta: the Refregier rule\n"
             "cfg = SimulationConfig(theta_e=0.005, lens_pix=(2.5, -2.5), grid=PixelGrid(npix, npix, 0.004))\n"
             "obs = simulate(cfg, 1)\ndata = ImageData.from_observation(obs)\n"
             "plt.imshow(np.asarray(obs['image']), origin='lower'); plt.title('sky-subtracted counts');"),
        md("## Fit θ_E\n`LensLikelihood` marginalises the shapelet coefficients (β = 0.03″); the best fit is a grid "
           "then Brent's method, the error the Δ(−2 ln L) = 1 crossings."),
        code("lk = LensLikelihood(data, ShapeletBasis(beta, nmax), cfg.lens_pix, theta_e_max=0.01)\n"
             "fit = lk.best_fit(0.001, 0.01)\nprint(fit.to_dict())\n"
             "thetas = np.linspace(0.001, 0.01, 31)\nneg2lnl, chi2 = lk.scan(thetas)\n"
             "plt.figure(); plt.plot(thetas, neg2lnl - neg2lnl.min()); plt.axvline(0.005, ls=':')\n"
             "plt.xlabel('theta_E [arcsec]'); plt.ylabel('Delta(-2 ln L)');"),
        code("assert abs(fit.theta_e - 0.005) < 5 * fit.sigma_laplace, fit\n"
             "assert 0.8 < fit.reduced_chi2 < 1.2, fit.reduced_chi2"),
        md("## Mass\nθ_E² = 4GM/(c² D_L) for a source far behind the lens; at 160 pc:"),
        code("m = mass_from_theta_e(fit.theta_e, 160.0)\n"
             "dm = 2 * m * fit.sigma_laplace / fit.theta_e  # theta_E error only (M ∝ θ_E²)\n"
             "print(f'M = {m:.2f} ± {dm:.2f} Msun at 160 pc (distance error not included)')"),
    ]
    return _finish(nb)


def _finish(nb):
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return nb


HEADER = ("import os\nimport warnings\nimport jax\nimport nsmass\nnsmass.enable_x64()\nnsmass.enable_compilation_cache()\n"
          "import numpy as np\nimport matplotlib\nmatplotlib.use('Agg')\nimport matplotlib.pyplot as plt\n"
          "import arviz as az\nwarnings.filterwarnings('ignore', category=FutureWarning)\n"
          "SMALL = os.environ.get('NSMASS_NOTEBOOK_FULL') is None")


def posterior_diagnostics():
    nb = nbf.v4.new_notebook()
    md, code = nbf.v4.new_markdown_cell, nbf.v4.new_code_cell
    nb.cells = [
        md("# Posterior diagnostics for one simulated lens\n\n"
           "Full NUTS on the NumPyro model (shapelet coefficients sampled, Poisson counts, lens position with "
           "an astrometric prior, distance from a parallax) and the checks to make before quoting a mass: "
           "trace, R-hat, ESS, energy, divergences and posterior-predictive residuals. `SMALL` shrinks the "
           "problem so CI runs it in about a minute; set `NSMASS_NOTEBOOK_FULL=1` for the paper's 71×71 "
           "pixels and 484 shapelets."),
        code(HEADER + "\nfrom nsmass.model import PixelGrid, ShapeletBasis\n"
             "from nsmass.model.simulate import SimulationConfig, simulate\n"
             "from nsmass.model.bayes import LensModelSpec, default_coef_sigma\n"
             "from nsmass.model.priors import LensPrior, DistancePrior\n"
             "from nsmass.inference.nuts import SamplerConfig, sample_posterior\n"
             "from nsmass.inference.posterior import to_inference_data\n"
             "from nsmass.inference.diagnostics import summarize, format_table\n"
             "from nsmass.plots.posterior import plot_residuals"),
        md("## Simulate\nθ_E = 0.006″ (a 1.4 M☉ neutron star at ~350 pc), lens at (2.5, −2.5) pixels from the "
           "central pixel."),
        code("npix, nmax, beta, photons = (21, 6, 0.015, 8e5) if SMALL else (71, 21, 0.03, 3.5e6)\n"
             "grid = PixelGrid(npix, npix, 0.004)\n"
             "cfg = SimulationConfig(theta_e=0.006, lens_pix=(2.5, -2.5), grid=grid, photons=photons)\n"
             "obs = simulate(cfg, 3)\ncounts = np.asarray(obs['raw'])  # raw counts: image + sky\n"
             "plt.imshow(np.asarray(obs['image']), origin='lower'); plt.colorbar(); plt.title('image - sky');"),
        md("## Model and sampler\nThe lens position prior is 0.3 pixel (an optical position); the distance comes "
           "from a parallax of 2.9 ± 0.3 mas. NUTS uses the Laplace (MAP-Hessian) dense mass matrix."),
        code("spec = LensModelSpec(grid, ShapeletBasis(beta, nmax), default_coef_sigma(obs['image'], grid.pixscale),\n"
             "                     LensPrior(2.5, -2.5, 0.3), distance=DistancePrior.parallax(2.9, 0.3),\n"
             "                     sky=float(obs['sky']))\n"
             "cfg_s = SamplerConfig(chains=2, warmup=200, samples=300, progress=False) if SMALL else SamplerConfig()\n"
             "res = sample_posterior(spec, counts, model='full', config=cfg_s)\n"
             "idata = to_inference_data(res, ppc_draws=40)\n"
             "print(res.wall_s, 'gradients per chain:', res.grad_evals_warmup + res.grad_evals_sampling)"),
        md("## Summary: R-hat, ESS, MCSE and the warnings"),
        code("rows, warns = summarize(idata)\nprint(format_table(rows))\nprint('\\n'.join(warns) or 'no warnings')"),
        md("## Trace and energy\nOverlapping, stationary chains; the marginal and transition energy "
           "distributions should match (E-BFMI well above 0.3)."),
        code("az.plot_trace(idata, var_names=['theta_e', 'mass', 'lens_x', 'lens_y'], compact=False);\n"
             "az.plot_energy(idata); print('E-BFMI per chain:', az.bfmi(idata))"),
        md("## Divergences and tree depth"),
        code("ss = idata.sample_stats\nprint('divergences:', int(ss['diverging'].sum()), "
             "' tree depth (mean / max):', float(ss['tree_depth'].mean()), int(ss['tree_depth'].max()))\n"
             "az.plot_pair(idata, var_names=['theta_e', 'lens_x', 'lens_y'], divergences=True);"),
        md("## Posterior-predictive residuals\nThe normalised residuals of the posterior-mean model should look "
           "like N(0, 1) noise with no structure around the lens."),
        code("stats = plot_residuals(idata, 'residuals.png')\nprint(stats)\n"
             "from IPython.display import Image\nImage('residuals.png')"),
        code("assert int(ss['diverging'].sum()) == 0\n"
             "# with K fitted parameters the residual chi2 per pixel is (N - K)/N, not 1\n"
             "n, k = grid.npix, spec.basis.size + 1\n"
             "assert abs(stats['chi2_per_pixel'] - (n - k) / n) < 3 * np.sqrt(2 * (n - k)) / n, stats\n"
             "t = idata.posterior['theta_e'].values\nassert abs(t.mean() - 0.006) < 4 * t.std()"),
    ]
    return _finish(nb)


def analytic_vs_sampled():
    nb = nbf.v4.new_notebook()
    md, code = nbf.v4.new_markdown_cell, nbf.v4.new_code_cell
    nb.cells = [
        md("# Analytic vs sampled θ_E errors, and where the mass error comes from\n\n"
           "For one simulated image per case, the θ_E error from (1) the curvature of the analytic marginal "
           "likelihood, (2) the Monte-Carlo scatter of best fits (the paper's method), (3) collapsed NUTS "
           "(coefficients marginalised analytically) and (4) full NUTS (coefficients sampled). Then the mass "
           "posterior with a distance prior, split into its θ_E and D_L parts. `SMALL` runs one shrunken case; "
           "`NSMASS_NOTEBOOK_FULL=1` runs the four Table 1 cases at the paper's size (about half an hour; the "
           "stored result is `docs/reproduction/sampled/`, made by `nsmass compare`)."),
        code(HEADER + "\nfrom nsmass.model import PixelGrid, ShapeletBasis\n"
             "from nsmass.inference.nuts import SamplerConfig\n"
             "from nsmass.inference.comparison import (TABLE1_CASES, DISTANCE_SCENARIOS, compare_case,\n"
             "                                         mass_budget, comparison_markdown, plot_comparison)\n"
             "from IPython.display import Markdown, Image"),
        code("if SMALL:\n"
             "    grid, basis, photons = PixelGrid(21, 21, 0.004), ShapeletBasis(0.015, 6), 8e5\n"
             "    cases, mc = [{'theta_e': 0.006, 'lens_pix': (2.5, -2.5)}], 0  # MC: tested in tests/inference\n"
             "    sampler = SamplerConfig(chains=2, warmup=150, samples=300, progress=False)\n"
             "else:\n"
             "    grid, basis, photons = PixelGrid(), ShapeletBasis(0.03, 21), 3.5e6\n"
             "    cases, mc = TABLE1_CASES, 100\n"
             "    sampler = SamplerConfig(chains=4, warmup=500, samples=1000, progress=False)\n"
             "results = [compare_case(c['theta_e'], c['lens_pix'], grid=grid, basis=basis, photons=photons,\n"
             "                        mc_realizations=mc, sampler=sampler) for c in cases]"),
        md("## Mass error with a distance prior\nA 1.4 M☉ lens at 160 pc ± 10 % (θ_E = 0.0084″) and at 1.7 kpc "
           "± 20 % (θ_E = 0.0026″, a DM distance, log-normal). M ∝ θ_E² D_L, so "
           "Var(ln M) = 4 Var(ln θ_E) + Var(ln D_L)."),
        code("budgets = [mass_budget(sc, grid=grid, basis=basis, photons=photons, sampler=sampler)\n"
             "           for sc in (DISTANCE_SCENARIOS[1:] if SMALL else DISTANCE_SCENARIOS)]  # SMALL: the DM distance\n"
             "plot_comparison(results, 'comparison.png')\n"
             "display(Markdown(comparison_markdown(results, budgets)))\nImage('comparison.png')"),
        md("## Checks\nCollapsed and full NUTS must agree with each other and with the curvature error; the "
           "mass error must be the quadrature sum of its two parts."),
        code("for c in results:\n"
             "    co, fu, cu = c['collapsed'], c['full'], c['curvature']\n"
             "    assert abs(co['mean'] - fu['mean']) < 0.5 * co['sd'], c\n"
             "    assert abs(fu['sd'] / co['sd'] - 1) < 0.15 and abs(co['sd'] / cu['sigma'] - 1) < 0.15, c\n"
             "for b in budgets:\n"
             "    # theta_E and D_L are independent a posteriori: Var(ln M) is the sum of its two parts\n"
             "    assert abs(b['var_lnM'] / (b['var_2ln_theta'] + b['var_ln_distance']) - 1) < 0.2, b\n"
             "    assert abs(b['mass_rel_sd'] ** 2 / (b['theta_rel_sd_x2'] ** 2 + b['distance_rel_sd'] ** 2) - 1) < 0.3"),
    ]
    return _finish(nb)


if __name__ == "__main__":
    HERE.mkdir(exist_ok=True)
    for name, make in (("quickstart", quickstart), ("posterior_diagnostics", posterior_diagnostics),
                       ("analytic_vs_sampled", analytic_vs_sampled)):
        nbf.write(make(), HERE / f"{name}.ipynb")
        print("wrote", HERE / f"{name}.ipynb")
