"""Study: can the PSF's halo be applied on pixels instead of sub-pixels (a two-scale operator)?

    .venv/bin/python benchmarks/studies/psf_split.py

A scan's likelihood build is dominated by the FFT of the PSF-padded sub-pixel field, one per
shapelet (``nsmass.model.instrument``).  A two-scale operator would convolve only the PSF's
core ``P T`` on sub-pixels (``T`` = 1 inside ``r1``, a sin^2 taper to 0 over one pixel
beyond) -- on a field padded by ``r1`` instead of the whole kernel's radius -- and its halo
``P (1 - T)`` on pixels, applied to the sky's pixel means (exact where the sky is constant
within a pixel).  This measures that approximation against the exact operator on the
benchmark's set-up (``benchmarks/bench_default_scan.py``: 41 x 41 pixels of 4 mas, the 30-m H
PSF given at 0.8 mas and resampled to 1.33 mas, ~2e6 photons): a lensed structured source
(order-law shapelets, n_max 30, beta 0.015", theta_E 0.01") and a point source, each
through both operators.  ``chi2`` is the sum of (difference)^2 / variance with the image's own
variance -- a model error of chi2 ~ 1 can move theta_E by up to ~1 sigma.  Also the
sub-pixel field the core needs, against the whole kernel's.

Writes ``docs/reproduction/psf_split.json`` and ``psf_split.md``.
"""

import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.signal import fftconvolve

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "docs" / "reproduction"
R1_MAS = (12, 20, 30, 45, 60)


def measure():
    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import tempfile

    from bench_default_scan import image
    from nsmass.model.core.lens import deflect
    from nsmass.model.core.shapelets import shapelet_basis
    from nsmass.model.instrument import Instrument
    from nsmass.model.psf import PSF
    from nsmass.model.psf_sampling import coarsest_sampling
    from nsmass.model.shapelets import ShapeletBasis
    from nsmass.observation.io import read_fits

    with tempfile.TemporaryDirectory() as tmp:
        image(41, Path(tmp) / "real41.fits")
        d = read_fits(Path(tmp) / "real41.fits")
    psf, _ = coarsest_sampling(d.psf, d.pixscale)
    inst = Instrument(d.grid, psf)
    k = inst._k
    P = np.asarray(psf.kernel)
    c = P.shape[0] // 2
    yy, xx = (np.mgrid[:P.shape[0], :P.shape[1]] - c) * psf.scale
    r = np.hypot(xx, yy)
    var = 1.0 / np.asarray(d.weights)
    X, Y = inst.sub_coordinates()
    b = ShapeletBasis(0.015, 30, "triangular")
    n1, n2 = b.indices
    coef = np.random.default_rng(2).normal(size=b.size) * 222 * (1.0 + n1 + n2) ** -1.45
    coef[0] = abs(coef[0]) * 3
    zx, zy = d.grid.pix_to_arcsec(2.5, -2.5)
    px, py, at = deflect(jnp.asarray(X.ravel()), jnp.asarray(Y.ravel()), zx, zy, 0.01 ** 2)
    v = np.asarray(shapelet_basis(px, py, 0.015, np.asarray(n1), np.asarray(n2), 30)) @ coef
    v = np.where(np.asarray(at), 0.0, v).reshape(inst.sub_shape)
    exact = np.asarray(inst.apply(jnp.asarray(v)))
    scale = float(np.asarray(d.image).sum() / exact.sum())
    v, exact = v * scale, exact * scale
    pt = np.zeros(inst.sub_shape)
    pt[inst.sub_shape[0] // 2 + 1, inst.sub_shape[1] // 2 + 1] = exact.sum()
    pt_exact = np.asarray(inst.apply(jnp.asarray(pt)))

    def split(v, r1, w):
        taper = np.where(r <= r1, 1.0, np.sin(0.5 * np.pi * np.clip((r1 + w - r) / w, 0, 1)) ** 2)
        core, halo = P * taper, P * (1 - taper)
        half = min(int(np.ceil((r1 + w) / psf.scale)), c)
        kc = core[c - half:c + half + 1, c - half:c + half + 1]
        ci = Instrument(d.grid, PSF(kc, psf.scale, "optical", "core"), supersample=inst.supersample)
        off = (inst.pad - ci.pad) * k
        vc = v[off:off + ci.sub_shape[0], off:off + ci.sub_shape[1]]
        img_core = np.asarray(ci.apply(jnp.asarray(vc))) * (kc.sum() / np.asarray(ci.psf.kernel).sum())
        q = fftconvolve(fftconvolve(halo, np.ones((k, k))), np.ones((k, k))) / k**2  # both pixel boxes
        hq = q.shape[0] // 2
        D = hq // k
        tk = q[hq - k * D:hq + k * D + 1:k, hq - k * D:hq + k * D + 1:k]
        H, W = v.shape
        vbar = v.reshape(H // k, k, W // k, k).mean(axis=(1, 3))
        full = fftconvolve(vbar, tk)
        o = D + inst.pad
        return img_core + full[o:o + d.grid.ny, o:o + d.grid.nx], ci.sub_shape

    rows = []
    for r1 in R1_MAS:
        s, shape = split(v, r1 / 1e3, d.grid.pixscale)
        sp, _ = split(pt, r1 / 1e3, d.grid.pixscale)
        rows.append({"r1_mas": r1, "core_field": list(shape), "whole_field": list(inst.sub_shape),
                     "fft_points_ratio": float(np.prod(inst.sub_shape) / np.prod(shape)),
                     "galaxy_max_diff_of_peak": float(np.abs(s - exact).max() / exact.max()),
                     "galaxy_chi2": float(np.sum((s - exact) ** 2 / var)),
                     "point_max_diff_of_peak": float(np.abs(sp - pt_exact).max() / pt_exact.max())})
    return {"setup": "41 x 41 pixels of 4 mas, 30-m H PSF (0.8 mas given, 1.33 mas used), ~2e6 photons, "
                     "lensed order-law shapelets (n_max 30) at theta_E 0.01\"", "rows": rows}


def markdown(res):
    lines = ["# A two-scale PSF operator: the halo on pixels", "",
             "Written by `benchmarks/studies/psf_split.py` (do not edit by hand). " + res["setup"] + ". The PSF's "
             "core (radius r1, tapered over one pixel) on 1.33-mas sub-pixels, its halo on 4-mas pixels applied to the "
             "sky's pixel means, against the exact operator (the whole kernel on sub-pixels). chi2: the difference's "
             "sum of squares over the image's own variance (~1 can move theta_E by up to ~1 sigma).", "",
             "| r1 [mas] | core's sub-pixel field | FFT points saved | galaxy: max diff / peak | galaxy: chi2 of the "
             "difference | point source: max diff / peak |", "|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['r1_mas']} | {r['core_field'][0]} x {r['core_field'][1]} (of {r['whole_field'][0]} x "
                     f"{r['whole_field'][1]}) | {r['fft_points_ratio']:.2f} x | {r['galaxy_max_diff_of_peak']:.1e} | "
                     f"{r['galaxy_chi2']:.2f} | {r['point_max_diff_of_peak']:.1e} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    res = measure()
    (OUT / "psf_split.json").write_text(json.dumps(res, indent=1) + "\n")
    (OUT / "psf_split.md").write_text(markdown(res))
    print(markdown(res))
