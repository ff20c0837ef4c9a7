"""Figures (matplotlib, Agg backend; written atomically as PNG)."""

import io

import numpy as np

from ..observation.io import atomic_write_bytes

__all__ = ["plot_lensed_image", "plot_chi2_curve", "plot_mc_histogram", "plot_psf", "plot_scatter_and_bias"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path):
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    _plt().close(fig)
    atomic_write_bytes(path, buf.getvalue())


def plot_lensed_image(image, grid, lens_pix, theta_e, path, title=None):
    """Paper Fig. 1: the sky-subtracted lensed image, circle of radius 2 theta_E at the lens.
    Axes in pixels from the central pixel (x = FITS axis 1, y = axis 2)."""
    plt = _plt()
    cx, cy = grid.centre
    ext = (-cx - 0.5, cx + 0.5, -cy - 0.5, cy + 0.5)
    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    im = ax.imshow(np.asarray(image), origin="lower", extent=ext, cmap="magma", interpolation="nearest")
    fig.colorbar(im, ax=ax, label="counts per pixel (sky subtracted)")
    r = 2 * theta_e / grid.pixscale
    ax.add_patch(plt.Circle(lens_pix, r, fill=False, color="cyan", lw=1.2))
    ax.plot(*lens_pix, "+", color="cyan", ms=6)
    ax.set_xlabel("x [pixel from centre]")
    ax.set_ylabel("y [pixel from centre]")
    ax.set_title(title or rf"$\theta_E$ = {theta_e:g}″, circle radius 2$\theta_E$")
    _save(fig, path)


def plot_chi2_curve(thetas, neg2lnl, chi2, dof, path, theta_true=None, best=None):
    """Paper Fig. 2: reduced effective chi^2 (-2 ln L / dof) and the residual chi^2/dof
    against theta_E, with the true value marked."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.2, 3.8))
    t = np.asarray(thetas)
    ax.plot(t, np.asarray(neg2lnl) / dof, "-", label=r"$-2\ln L$ / dof (effective $\chi^2$)")
    ax.plot(t, np.asarray(chi2) / dof, "--", label=r"residual $\chi^2$ / dof")
    if theta_true is not None:
        ax.axvline(theta_true, color="k", ls=":", label=rf"true $\theta_E$ = {theta_true:g}″")
    if best is not None:
        ax.axvline(best, color="C3", lw=0.8, label=rf"best fit {best:.5f}″")
    ax.set_xlabel(r"$\theta_E$ [arcsec]")
    ax.set_ylabel(f"value / dof (dof = {dof})")
    ax.legend(fontsize=8)
    _save(fig, path)


def plot_mc_histogram(best, theta_true, path, title=None):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.0, 3.6))
    b = np.asarray(best)
    ax.hist(b, bins=max(10, int(np.sqrt(b.size))), color="C0", alpha=0.8)
    ax.axvline(theta_true, color="k", ls=":", label="true")
    for q in np.percentile(b, [16, 50, 84]):
        ax.axvline(q, color="C3", lw=0.8)
    ax.set_xlabel(r"best-fit $\theta_E$ [arcsec]")
    ax.set_ylabel("realisations")
    ax.set_title(title or f"{b.size} realisations")
    ax.legend(fontsize=8)
    _save(fig, path)


def plot_psf(psf, path, title=None):
    """A PSF kernel (log scale) and its central row and column, in mas."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(9, 4))
    k = psf.kernel / psf.kernel.max()
    h = psf.half * psf.scale * 1e3
    off = (np.arange(psf.size) - psf.half) * psf.scale * 1e3
    fwhm = psf.fwhm() * 1e3
    im = ax[0].imshow(np.log10(np.clip(k, 1e-4, None)), origin="lower", extent=(-h, h, -h, h))
    fig.colorbar(im, ax=ax[0], label="log10 (PSF / peak)")
    ax[0].set(xlabel="x [mas]", ylabel="y [mas]", title=title or psf.name)
    ax[1].plot(off, k[psf.half], "o-", label="row through centre")
    ax[1].plot(off, k[:, psf.half], "s--", label="column")
    ax[1].set(xlabel="offset [mas]", ylabel="PSF / peak", title=f"FWHM {fwhm:.2f} mas")
    ax[1].legend()
    _save(fig, path)


def plot_scatter_and_bias(rows, series_key, x_key, path, *, series_label=None, x_label=None, x_order=None,
                          title=None):
    """Two bar panels, the Monte-Carlo scatter ``std / theta_e`` and ``bias / theta_e`` of
    study ``rows`` (dicts), one bar group per ``x_key`` value and one bar per ``series_key``
    value in it (``series_label(value)``, ``x_label(value)`` name them; missing rows are gaps)."""
    plt = _plt()
    series = list(dict.fromkeys(r[series_key] for r in rows))
    xs = list(x_order) if x_order is not None else list(dict.fromkeys(r[x_key] for r in rows))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    w = 0.8 / max(1, len(series))
    for j, s in enumerate(series):
        sel = [next((r for r in rows if r[series_key] == s and r[x_key] == x), None) for x in xs]
        pos = np.arange(len(xs)) + j * w
        lab = series_label(s) if series_label else str(s)
        axes[0].bar(pos, [r["std"] / r["theta_e"] if r and r["std"] is not None else np.nan for r in sel], w,
                    label=lab)
        axes[1].bar(pos, [r["bias"] / r["theta_e"] if r else np.nan for r in sel], w, label=lab)
    for ax, lab in zip(axes, ("MC scatter σ/θ_E", "bias / θ_E")):
        ax.set_xticks(np.arange(len(xs)) + 0.4 - w / 2)
        ax.set_xticklabels([x_label(x) if x_label else str(x) for x in xs])
        ax.set_ylabel(lab)
        ax.axhline(0, color="k", lw=0.5)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)

