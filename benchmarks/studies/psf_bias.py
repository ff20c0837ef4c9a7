"""Study: where the theta_E bias through an AO PSF comes from (noise-free fits).

Run (a few minutes per paper-size configuration on a 2-core machine):

    .venv/bin/python benchmarks/studies/psf_bias.py quick 4 none,J,J_S0.4,J_S0.4:shp,J_S0.4:shp:ss4
    .venv/bin/python benchmarks/studies/psf_bias.py paper 1 J,J_S0.4,J_S0.4:shp

Arguments: set-up (``quick`` = 31x31, n_max = 8; ``paper`` = 71x71, n_max = 21), the Table 1
case (1-4), and comma-separated configurations of ``nsmass.studies.telescope.CONFIGS`` with
modifiers: ``shp`` (the source = the least-squares shapelet expansion of the galaxy over
the padded field, exactly in the basis), ``ssK`` (the fit at K x K sub-pixels with the
PSF at pixscale/K), ``sssK`` (K x K sub-pixels, the PSF kept at pixscale/2), ``priorF``
(a Gaussian coefficient prior of F x the largest fitted amplitude), ``direct``.

Each line: the best fit of the simulator's noise-free image (sigma^2 = expected counts),
its curvature sigma, the residual-chi^2-only minimum of a +-3 sigma scan and the
first-order Occam shift -(d ln det A/d theta) sigma^2 / 2 -- the numbers of
docs/reproduction/telescope.md, "Where the bias through a PSF comes from".
"""
import sys
import time
from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from nsmass.observation.exposure import Exposure
from nsmass.inference.fit import LensLikelihood
from nsmass.model.instrument import Instrument
from nsmass.model.simulate import SimulationConfig, mean_counts
from nsmass.studies.paper import PAPER_BASIS, QUICK, TABLE1
from nsmass.studies.telescope import CONFIGS

jax.config.update("jax_enable_x64", True)

@dataclass(frozen=True, eq=False)
class ShapeletSource:
    basis: object
    coeffs: object
    def __call__(self, px, py):
        return self.basis.evaluate(px, py) @ jnp.asarray(self.coeffs)

def shapelet_galaxy(cfg, basis, ext):
    """LSQ shapelet coefficients of cfg.source on a square of half-side ext."""
    t = np.linspace(-ext, ext, 161)
    x, y = np.meshgrid(t, t)
    A = np.asarray(basis.evaluate(jnp.asarray(x.ravel()), jnp.asarray(y.ravel())))
    b = np.asarray(cfg.source(jnp.asarray(x.ravel()), jnp.asarray(y.ravel())))
    c = np.linalg.lstsq(A, b, rcond=None)[0]
    return ShapeletSource(basis, c)

def fit(cfg, sim_psf, fit_psf, basis, supersample=None, fit_scale_div=2, lo=0.2, hi=2.0, method="fast", prior=None):
    mu = np.asarray(mean_counts(cfg, psf=sim_psf))
    var = mu + cfg.sky_per_pixel
    ex = Exposure(mu, var, cfg.grid.pixscale)
    inst = None
    if fit_psf is not None:
        p = fit_psf(cfg.grid.pixscale / fit_scale_div)
        inst = Instrument(cfg.grid, p, supersample=supersample)
    th = cfg.theta_e
    L = LensLikelihood(ex, basis, cfg.lens_pix, instrument=inst, theta_e_max=hi * th, method=method)

    if prior is not None:
        a, _ = L.amplitudes(th)
        ps = prior * float(np.max(np.abs(a)))
        print(f"   amplitudes: max {np.max(np.abs(a)):.3g} rms {np.sqrt(np.mean(a**2)):.3g}; prior sigma {ps:.3g}")
        L = LensLikelihood(ex, basis, cfg.lens_pix, instrument=inst, theta_e_max=hi * th, method=method, prior_sigma=ps)
    r = L.best_fit(lo * th, hi * th)
    ts = np.linspace(th - 3 * r.sigma_laplace, th + 3 * r.sigma_laplace, 25)
    n2, c2 = L.scan(ts)
    def vertex(f):
        i = int(np.clip(np.argmin(f), 1, len(f) - 2))
        p = np.polyfit(ts[i - 1:i + 2], f[i - 1:i + 2], 2)
        return -p[1] / (2 * p[0])
    r.chi2_min = vertex(c2)
    r.ld_slope = np.polyfit(ts, n2 - c2, 1)[0]
    return r

if __name__ == "__main__":
    size = sys.argv[1]
    case = TABLE1[int(sys.argv[2]) - 1]
    grid = QUICK["grid"] if size == "quick" else SimulationConfig().grid
    basis = QUICK["basis"] if size == "quick" else PAPER_BASIS
    base = SimulationConfig(theta_e=case["theta_e"], lens_pix=tuple(case["lens_pix"]), grid=grid, supersample=5)
    exps = sys.argv[3].split(",")
    for e in exps:
        t0 = time.time()
        conf, *mods = e.split(":")
        sim_psf, fit_psf, _ = CONFIGS[conf]
        cfg, kw = base, {}
        for m in mods:
            if m == "shp":
                ext = max(grid.field) / 2 + 0.13
                cfg = replace(cfg, source=shapelet_galaxy(cfg, basis, ext))
            elif m.startswith("prior"):
                kw["prior"] = float(m[5:])
            elif m.startswith("sss"):
                kw["supersample"] = int(m[3:])
            elif m.startswith("ss"):
                s = int(m[2:])
                kw["supersample"] = kw["fit_scale_div"] = s
            elif m == "direct":
                kw["method"] = "direct"
        r = fit(cfg, sim_psf, fit_psf, basis, **kw)
        th = r.theta_e if hasattr(r, "theta_e") else r.best
        print(f"{size} case {sys.argv[2]} {e:22s} theta {th:.6f} rel {th/case['theta_e']-1:+.4%} "
              f"sigma {r.sigma_laplace:.2e} chi2r {r.reduced_chi2:.3f} chi2-min rel {r.chi2_min/case['theta_e']-1:+.4%} ld-shift {-r.ld_slope*r.sigma_laplace**2/2/case['theta_e']:+.4%} ({time.time()-t0:.0f}s)", flush=True)
