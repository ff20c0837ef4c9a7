"""Figures of a lens posterior (ArviZ InferenceData): trace, marginals, pairs, energy,
and the posterior-predictive residual image.  PNGs, written atomically."""

import os

import numpy as np

from . import _plt, _save

__all__ = ["posterior_figures", "plot_residuals"]

PLOT_VARS = ("theta_e", "mass", "distance", "lens_x", "lens_y", "sky")


def _sampled(idata):
    post = idata.posterior
    return [v for v in PLOT_VARS if v in post.data_vars and np.ptp(np.asarray(post[v])) > 0]


def plot_residuals(idata, path):
    """Data, posterior-mean model (+ sky) and the normalised residual
    ``(data - model) / sigma``, with the residual histogram against N(0, 1)."""
    plt = _plt()
    data = np.asarray(idata.observed_data["counts"], float)
    ppc = idata.posterior_predictive
    mu = np.asarray(ppc["model_image"]).mean(axis=(0, 1))
    sky = float(np.asarray(idata.posterior["sky"]).mean()) if "sky" in idata.posterior else _known_sky(idata)
    var = np.asarray(idata.constant_data["variance"], float)
    mask = np.asarray(idata.constant_data["mask"]).astype(bool)
    res = np.where(mask, np.nan, (data - mu - sky) / np.sqrt(var))
    fig, ax = plt.subplots(1, 4, figsize=(17, 4))
    for a, im, title in ((ax[0], data - sky, "data - sky [counts]"), (ax[1], mu, "posterior-mean model [counts]")):
        h = a.imshow(im, origin="lower", cmap="magma")
        a.set_title(title)
        fig.colorbar(h, ax=a, fraction=0.046)
    h = ax[2].imshow(res, origin="lower", cmap="RdBu_r", vmin=-4, vmax=4)
    ax[2].set_title("(data - model) / sigma")
    fig.colorbar(h, ax=ax[2], fraction=0.046)
    r = res[np.isfinite(res)]
    ax[3].hist(r, bins=60, density=True, color="0.6")
    xs = np.linspace(-5, 5, 200)
    ax[3].plot(xs, np.exp(-0.5 * xs**2) / np.sqrt(2 * np.pi), "k-", label="N(0, 1)")
    ax[3].set_title(f"residuals: mean {r.mean():.3f}, sd {r.std():.3f}, chi2/N {np.mean(r**2):.3f}")
    ax[3].legend()
    for a in ax[:3]:
        a.set_xlabel("column (FITS axis 1)")
        a.set_ylabel("row (FITS axis 2)")
    _save(fig, path)
    return {"mean": float(r.mean()), "sd": float(r.std()), "chi2_per_pixel": float(np.mean(r**2))}


def _known_sky(idata):
    import json

    sky = json.loads(idata.posterior.attrs["nsmass_spec"])["sky"]
    return float(sky) if not isinstance(sky, dict) else float(sky["mean"])


def posterior_figures(idata, outdir):
    """trace.png, posterior.png, pair.png, energy.png, residuals.png in ``outdir``."""
    import arviz as az

    plt = _plt()
    os.makedirs(outdir, exist_ok=True)
    names = _sampled(idata)
    paths = {}
    axes = az.plot_trace(idata, var_names=names, compact=False)
    _save(np.ravel(axes)[0].figure, p := os.path.join(outdir, "trace.png"))
    paths["trace"] = p
    axes = az.plot_posterior(idata, var_names=names, hdi_prob=0.68, point_estimate="mean")
    _save(np.ravel(axes)[0].figure, p := os.path.join(outdir, "posterior.png"))
    paths["posterior"] = p
    if len(names) > 1:
        axes = az.plot_pair(idata, var_names=names, kind="kde" if len(names) < 5 else "scatter",
                            divergences=True, marginals=True, figsize=(2.4 * len(names), 2.4 * len(names)))
        _save(np.ravel(axes)[0].figure, p := os.path.join(outdir, "pair.png"))
        paths["pair"] = p
    if "energy" in idata.sample_stats:
        ax = az.plot_energy(idata)
        _save(np.ravel(ax)[0].figure, p := os.path.join(outdir, "energy.png"))
        paths["energy"] = p
    if hasattr(idata, "posterior_predictive") and "model_image" in idata.posterior_predictive:
        paths["residuals"] = os.path.join(outdir, "residuals.png")
        plot_residuals(idata, paths["residuals"])
    plt.close("all")
    return paths
