"""Table 1 with a telescope: ``nsmass reproduce telescope``.

The paper's four Table 1 cases (photons, sky, galaxy and basis as the paper's), each as a
Monte-Carlo campaign through a PSF, the PSF in the fit:

* ``none``      -- no PSF (today's Table 1),
* ``J``         -- 30 m, 1.25 um, diffraction-limited (Airy, lambda/D = 8.6 mas),
* ``J_S0.4``    -- J with Strehl 0.4 and a 60-mas Gaussian halo,
* ``K_S0.7``    -- 30 m, 2.2 um, Strehl 0.7 and a 60-mas halo,

and, on images made through the J PSF, how well a user must know it:

* ``J_ignored`` -- fitted without a PSF,
* ``J_wide5``   -- fitted with a PSF 5 % too wide (Airy at 1.05 x the wavelength),
* ``J_narrow5`` -- fitted with a PSF 5 % too narrow (0.95 x).

Images come from the simulator's own route (ray tracing on 5x5 sub-pixels of a padded
field, its own rendering of the PSF at that scale, scipy FFT); the fit samples the sky on
2x2 sub-pixels and uses the PSF sampled at 2 mas.  Each configuration's MC scatter, median
curvature error and bias go into ``telescope.json``/``telescope.md`` with a figure.
"""

from pathlib import Path

import numpy as np

from ..inference.montecarlo import CampaignSpec, run_campaign
from ..inference.rules import at_bracket_edge
from ..model.bands import HALO_FWHM, diffraction_limited
from ..model.psf import PSF
from ..model.simulate import SimulationConfig
from ..observation.io import atomic_write_text, write_json
from .paper import PAPER_BASIS, QUICK, TABLE1

__all__ = ["CONFIGS", "run_telescope", "telescope_markdown"]

def _airy(band, factor=1.0):
    return lambda s: diffraction_limited(band, s, factor)


def _strehl(band, strehl):
    return lambda s: PSF.strehl_mix(diffraction_limited(band, s), strehl, HALO_FWHM)


# name -> (simulator's PSF, fit's PSF; None = no PSF), description
CONFIGS = {
    "none": (None, None, "no PSF (the paper's Table 1)"),
    "J": (_airy("J"), _airy("J"), "30 m, J (1.25 um), diffraction-limited"),
    "J_S0.4": (_strehl("J", 0.4), _strehl("J", 0.4), "J, Strehl 0.4 + 60-mas halo"),
    "K_S0.7": (_strehl("K", 0.7), _strehl("K", 0.7), "30 m, K (2.2 um), Strehl 0.7 + 60-mas halo"),
    "J_ignored": (_airy("J"), None, "images through J, fitted without a PSF"),
    "J_wide5": (_airy("J"), _airy("J", 1.05), "images through J, fitted with a PSF 5 % too wide"),
    "J_narrow5": (_airy("J"), _airy("J", 0.95), "images through J, fitted with a PSF 5 % too narrow"),
}


def campaign(case, config, *, quick=False, seed=0, method="fast"):
    """The :class:`CampaignSpec` of one Table 1 case through one configuration."""
    sim_psf, fit_psf, _ = CONFIGS[config]
    grid = QUICK["grid"] if quick else SimulationConfig().grid
    basis = QUICK["basis"] if quick else PAPER_BASIS
    sim = SimulationConfig(theta_e=case["theta_e"], lens_pix=tuple(case["lens_pix"]), grid=grid,
                           supersample=5 if sim_psf is not None else 1)
    # a PSF blurs the signal: the bracket is wider than the paper's 0.5-1.5 x theta_E
    lo, hi = 0.2 * case["theta_e"], 2.0 * case["theta_e"]
    psf = None if fit_psf is None else fit_psf(grid.pixscale / 2)
    return CampaignSpec(sim=sim, basis=basis, bracket=(lo, hi), variance="data", seed=seed, method=method,
                        psf=psf, sim_psf=sim_psf)


def telescope_markdown(rows, n, quick):
    head = ("| case | θ_E (″) | lens (pix) | configuration | MC std (″) | σ/θ_E | median curvature σ (″) | "
            "bias (″) | bias / std. error | fits at bracket edge |\n|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        lines.append(f"| {r['case']} | {r['theta_e']:g} | ({r['lens_pix'][0]:g}, {r['lens_pix'][1]:g}) | "
                     f"{r['config']} | {r['std']:.5f} | {r['std'] / r['theta_e']:.3f} | {r['sigma_curv']:.5f} | "
                     f"{r['bias']:+.5f} | {r['bias_se']:+.1f} | {r['at_bracket_edge']} |")
    note = (f"\n{n} Poisson realisations per case and configuration, σ² = raw counts. "
            + ("**QUICK set-up (31×31 pixels, n_max = 8, β = 0.02″): a check of the pipeline, not the forecast.**"
               if quick else "The paper's set-up (71×71 pixels of 4 mas, n_max = 21, β = 0.03″)."))
    return head + "\n".join(lines) + "\n" + note + "\n"


def run_telescope(out, n=300, seed=0, quick=False, cases=None, configs=None, batch=8, progress=True,
                  method="fast"):
    """Run the campaigns (checkpointed under ``out/checkpoints``) and write
    ``telescope.json``, ``telescope.md`` and ``telescope.png``; returns the rows."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cases = list(range(len(TABLE1))) if cases is None else list(cases)
    configs = list(CONFIGS) if configs is None else list(configs)
    rows = []
    for k in cases:
        case = TABLE1[k]
        for c in configs:
            spec = campaign(case, c, quick=quick, seed=seed, method=method)
            res = run_campaign(spec, n, checkpoint=out / "checkpoints" / f"case{k + 1}_{c}.npz", batch=batch,
                               progress=progress, desc=f"case {k + 1} {c}")
            best = np.asarray(res.best)
            h = np.asarray(res.curvature)
            se = float(best.std(ddof=1) / np.sqrt(best.size)) if best.size > 1 else float("nan")
            lo, hi = spec.bracket
            rows.append({"case": k + 1, "theta_e": case["theta_e"], "lens_pix": list(case["lens_pix"]), "config": c,
                         "description": CONFIGS[c][2], **res.summary(),
                         "sigma_curv": float(np.median(np.sqrt(2.0 / h[h > 0]))) if np.any(h > 0) else float("nan"),
                         "bias": float(best.mean() - case["theta_e"]),
                         "bias_se": float((best.mean() - case["theta_e"]) / se) if se > 0 else float("nan"),
                         "at_bracket_edge": int(np.sum(at_bracket_edge(best, lo, hi))),
                         "psf": None if spec.psf is None else spec.psf.name, "method": spec.method})
    md = "# Table 1 with a telescope: θ_E precision and bias through the PSF\n\n" + telescope_markdown(rows, n, quick)
    atomic_write_text(out / "telescope.md", md)
    write_json(out / "telescope.json", {"rows": rows, "n": n, "seed": seed, "quick": quick})
    _figure(rows, out / "telescope.png")
    return rows


def _figure(rows, path):
    from ..plots import plot_scatter_and_bias

    plot_scatter_and_bias(rows, "config", "case", path, x_order=sorted({r["case"] for r in rows}),
                          x_label=lambda k: f"case {k}")
