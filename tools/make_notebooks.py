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
        code("import os\nimport jax\njax.config.update('jax_enable_x64', True)  # likelihood work needs float64\n"
             "import numpy as np\nimport matplotlib\nmatplotlib.use('Agg')\nimport matplotlib.pyplot as plt\n"
             "from nsmass.model import PixelGrid, ShapeletBasis\n"
             "from nsmass.model.simulate import SimulationConfig, simulate\n"
             "from nsmass.data import ImageData\nfrom nsmass.inference.fit import LensLikelihood\n"
             "from nsmass.units import mass_from_theta_e\n"
             "SMALL = os.environ.get('NSMASS_NOTEBOOK_FULL') is None"),
        md("## Simulate\nOffsets are in pixels from the central pixel: x along FITS axis 1 (columns), "
           "y along axis 2 (rows)."),
        code("npix, nmax = (41, 12) if SMALL else (71, 21)\n"
             "cfg = SimulationConfig(theta_e=0.005, lens_pix=(2.5, -2.5), grid=PixelGrid(npix, npix, 0.004))\n"
             "obs = simulate(cfg, 1)\ndata = ImageData.from_observation(obs)\n"
             "plt.imshow(np.asarray(obs['image']), origin='lower'); plt.title('sky-subtracted counts');"),
        md("## Fit θ_E\n`LensLikelihood` marginalises the shapelet coefficients (β = 0.03″); the best fit uses "
           "autodiff Newton steps and the error the Δ(−2 ln L) = 1 crossings."),
        code("lk = LensLikelihood(data, ShapeletBasis(0.03, nmax), cfg.lens_pix, theta_e_max=0.01)\n"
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
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return nb


if __name__ == "__main__":
    HERE.mkdir(exist_ok=True)
    nbf.write(quickstart(), HERE / "quickstart.ipynb")
    print("wrote", HERE / "quickstart.ipynb")
