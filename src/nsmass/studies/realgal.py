"""``nsmass reproduce realgal``: theta_E from real galaxies, by source model.

Images are rendered by lenstronomy (:mod:`nsmass.studies.render`), never by nsmass's
simulator: padded field, 5 x 5 sub-pixels, the whole 0.8-mas kernel convolved at the
sub-pixel scale, then Poisson noise on image + sky.  Each image draws (from its seed):

* a source: one of the HST/ACS AEGIS stamps of ``data/galaxies`` (F814W and F606W; sky
  removed, Gaussian-smoothed by 1 stamp pixel -- which blurs them by that much -- clipped
  at 0), rotated, flipped half the time, its larger side spanning 0.15-0.35";
* a PSF: the 30-m J, H or K band, NFIRAOS-like -- an obscured Airy core (D = 30 m,
  obscuration 0.1) holding the Strehl of 193 nm RMS on axis by the Marechal rule
  (0.39 / 0.58 / 0.74) plus a Moffat halo (beta 2.5, FWHM 60 mas);
* theta_E uniform in [0.004, 0.012]", the lens within 4 pixels of the centre (never on a
  pixel centre), and in half the images 3e4 photons of the lens's own light (fitted with
  ``lens_light="point"``, its flux reported).

Every image is fitted with each source model of :data:`MODELS` exactly as ``nsmass scan``
does (the fit is given the PSF at 2 mas, as a user's file would be).  Results are written
after every image (``realgal.jsonl``: resumable), and the tables (``realgal.md``,
``realgal.json``) and figure (``realgal.png``) from them.
"""

import json
import math
import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..inference.fit import LensLikelihood
from ..inference.source import choose_source, refine_choice
from ..model.bands import BANDS_UM, adaptive_optics
from ..model.shapelets import ShapeletBasis
from ..model.sources import from_stamp
from ..observation.exposure import ImageData
from ..observation.io import atomic_write_text, read_real_galaxy, write_json
from .render import pad_to_pixels, render_lensed, stamp_source

__all__ = ["BANDS", "MODELS", "ALL_MODELS", "draw_image", "fit_image", "run_realgal", "realgal_markdown", "study_snr"]

PIX, NPIX, QUICK_NPIX = 0.004, 41, 21
PHOTONS, SKY, LENS_FLUX = 2e6, 8680.0, 3e4
BANDS = BANDS_UM
THETA_RANGE = (0.5 * 0.004, 1.5 * 0.012)  # the fits' theta_E range [arcsec], about the drawn 0.004-0.012
MODELS = ("auto", "shapelets")  # shapelets: the paper's flat prior, beta 0.03", n_max 12 (8 with --quick)
ALL_MODELS = MODELS + ("patch",)  # patch: auto plus a local GP patch about the lens (inference.local_source)
GALAXIES = [("F814w", i) for i in range(5)] + [("F606w", i) for i in range(5)]
KNOTS = [("knots", j) for j in range(10)]  # GalSim RandomKnots galaxies (--sources knots)
SOURCE_SETS = {"aegis": GALAXIES, "knots": KNOTS}


def band_psf(band, scale, half_arcsec=0.1):
    """The band's NFIRAOS-like PSF sampled at ``scale`` [arcsec] (:func:`nsmass.model.bands.adaptive_optics`)."""
    return adaptive_optics(band, scale, half_arcsec)


def _stamp(galaxies, band, index):
    """The stamp prepared as :func:`~nsmass.model.sources.from_stamp` does (sky off, smoothed
    by 1 stamp pixel, clipped at 0) and its name."""
    stamp, meta = read_real_galaxy(Path(galaxies) / f"AEGIS_{band}_catalog.fits", index)
    name = f"AEGIS {meta['IDENT']} {band.upper()}"
    return from_stamp(stamp, 1.0, sky=meta["NOISE_MEAN"], smooth_pix=1.0, name=name).stamp, name


def knots_stamp(j, npix=96):
    """GalSim's clumpy star-forming galaxy ``j``: 40 % of the light in 30-60 knots
    (``RandomKnots`` drawn from an exponential disc, each a Gaussian of sigma 0.08 half-light
    radii), 60 % in
    the disc, sheared to an axis ratio 0.4-1; a noise-free stamp spanning 5.8 half-light radii,
    and its name."""
    import galsim

    r = np.random.default_rng([7, j])
    knots = galsim.RandomKnots(npoints=int(r.integers(30, 61)), rng=galsim.BaseDeviate(100 + j),
                               profile=galsim.Exponential(half_light_radius=1.0, flux=0.4))
    knots = galsim.Convolve(knots, galsim.Gaussian(sigma=0.08))
    disc = galsim.Exponential(half_light_radius=1.0, flux=0.6)
    gal = (knots + disc).shear(q=float(r.uniform(0.4, 1.0)), beta=float(r.uniform(0, np.pi)) * galsim.radians)
    return gal.drawImage(nx=npix, ny=npix, scale=5.76 / npix, method="no_pixel").array.astype(float), \
        f"GalSim RandomKnots {j}"


def draw_image(i, seed, galaxies, quick=False, sources=("aegis",), photons=PHOTONS):
    """Image ``i`` of the study: ``(ImageData, truth dict)``.  ``sources``: the source sets
    drawn from (:data:`SOURCE_SETS`; the AEGIS stamps alone keep the draws of earlier runs);
    ``photons``: the lensed galaxy's (the draws are the same for any: only the counts scale)."""
    rng = np.random.default_rng([seed, i])
    pool = [g for name in sources for g in SOURCE_SETS[name]]
    band_g, idx = pool[rng.integers(len(pool))]
    stamp, name = knots_stamp(idx) if band_g == "knots" else _stamp(galaxies, band_g, idx)
    if rng.random() < 0.5:
        stamp = stamp[:, ::-1]
    band = list(BANDS)[rng.integers(3)]
    npix = QUICK_NPIX if quick else NPIX
    truth = {"galaxy": name, "band": band, "span": float(rng.uniform(0.15, 0.35)),
             "rotation": float(rng.uniform(0, 2 * np.pi)), "theta_e": float(rng.uniform(0.004, 0.012)),
             "lens_pix": [float(v) for v in np.round(rng.uniform(-4, 4, 2)) + rng.uniform(0.2, 0.8, 2)],
             "lens_flux": LENS_FLUX if rng.random() < 0.5 else 0.0, "npix": npix}
    sub = 3 if quick else 5
    kernel = band_psf(band, PIX / sub, half_arcsec=0.05 if quick else 0.1)
    lx, ly = (v * PIX for v in truth["lens_pix"])
    img = render_lensed(stamp_source(stamp, truth["span"], rotation=truth["rotation"]), truth["theta_e"], (lx, ly),
                        npix=npix, pixscale=PIX, kernel=kernel.kernel, supersample=sub)
    mu = img / img.sum() * photons
    if truth["lens_flux"]:
        mu = mu + truth["lens_flux"] * _point(kernel, npix, lx, ly, sub)
    counts = rng.poisson(mu + SKY).astype(float)
    psf = band_psf(band, PIX / 2, half_arcsec=0.05 if quick else 0.1)
    return ImageData(counts - SKY, mu + SKY, PIX, psf=psf), truth


def study_snr(truth, photons=PHOTONS):
    """The expected S/N of a study image's total flux (what
    :func:`~nsmass.inference.systematics.image_snr` measures on the image): the galaxy's
    ``photons`` plus the lens's, over the root of their counts and the sky's."""
    signal = photons + truth["lens_flux"]
    return float(signal / math.sqrt(truth["npix"] ** 2 * SKY + signal))


def _point(kernel, npix, x0, y0, sub):
    """A unit point source at ``(x0, y0)`` through ``kernel`` (at ``PIX / sub``): lenstronomy's
    own point-source rendering (its ``SourceModel`` of a ``LENSED_POSITION`` without lensing)."""
    from lenstronomy.Data.imaging_data import ImageData as LData
    from lenstronomy.Data.psf import PSF as LPSF
    from lenstronomy.ImSim.image_model import ImageModel
    from lenstronomy.PointSource.point_source import PointSource

    k, _ = pad_to_pixels(kernel.kernel, sub)
    c = (npix - 1) / 2
    data = LData(image_data=np.zeros((npix, npix)), transform_pix2angle=np.eye(2) * PIX, ra_at_xy_0=-c * PIX,
                 dec_at_xy_0=-c * PIX)
    psf = LPSF(psf_type="PIXEL", kernel_point_source=k, point_source_supersampling_factor=sub)
    model = ImageModel(data, psf, point_source_class=PointSource(["UNLENSED"]),
                       kwargs_numerics={"supersampling_factor": sub, "point_source_supersampling_factor": sub})
    img = model.image(kwargs_ps=[{"ra_image": [x0], "dec_image": [y0], "point_amp": [1.0]}], unconvolved=False,
                      source_add=False, lens_light_add=False, point_source_add=True)
    return np.asarray(img, float) / float(np.sum(img))


def fit_image(data, truth, model):
    """One source model's fit of one image, as ``nsmass scan`` makes it: a dict."""
    lo, hi = THETA_RANGE
    lens_light = "point" if truth["lens_flux"] else None
    t0 = time.time()
    row = {}
    if model in ("auto", "patch"):  # the patch starts from the evidence's shapelets
        ch = choose_source(data, truth["lens_pix"], math.sqrt(lo * hi), lens_light=lens_light, theta_range=(lo, hi))
        basis, sigma = ch.basis, ch.prior_sigma
        row["chosen"] = {"nmax": basis.n_max, "beta": basis.beta, "amplitude": ch.prior.amplitude,
                         "decay": ch.prior.decay, "warnings": ch.warnings}
    elif model == "shapelets":
        basis, sigma = ShapeletBasis(0.03 if truth["npix"] == NPIX else 0.02, 12 if truth["npix"] == NPIX else 8), None
    else:
        raise InputError(f"unknown source model {model!r}: choose from {', '.join(ALL_MODELS)}")
    lk = LensLikelihood(data, basis, truth["lens_pix"], theta_e_max=hi, prior_sigma=sigma, method="direct",
                        lens_light=lens_light)
    if model in ("auto", "patch"):  # as scan: the prior again at the fitted theta_E, refitted if it moved
        t_fit = lk.best_fit(lo, hi, n_grid=12, locate=True)
        ch, moved = refine_choice(ch, data, truth["lens_pix"], t_fit, lens_light=lens_light, likelihood=lk)
        row["chosen"].update({"amplitude": ch.prior.amplitude, "decay": ch.prior.decay, "refitted": moved})
        if moved:
            basis, sigma = ch.basis, ch.prior_sigma
            lk = LensLikelihood(data, basis, truth["lens_pix"], theta_e_max=hi, prior_sigma=sigma, method="direct",
                                lens_light=lens_light)
    f = lk.best_fit(lo, hi, n_grid=12)
    m = lk.misfit(f)
    row.update({"theta_e": f.theta_e, "err_minus": f.err_minus, "err_plus": f.err_plus, "sigma": f.sigma_laplace,
                "reduced_chi2": f.reduced_chi2, "chi2_sigma": f.chi2_sigma, "near_sigma": m["sigma"],
                "warned": bool(f.problems() or lk.misfit_problems(m)), "limit95": f.limit_dict()})
    if model == "patch":  # theta_E and its errors from the patch posterior; the misfit tests stay the shapelets'
        from ..inference.local_source import fit_with_patch

        coarse = {} if truth["npix"] == NPIX else {"n_grid": 5, "refine": 7}  # --quick: the pipeline, not the numbers
        pf = fit_with_patch(data, truth["lens_pix"], basis, ch.prior, f.theta_e, (lo, hi), lens_light=lens_light,
                            **coarse)
        row["chosen"].update({"patch_sigma": pf.sigma, "patch_ell": pf.ell, "evidence_gain": pf.evidence_gain,
                              "warnings": ch.warnings + pf.warnings})
        row.update({"theta_e": pf.theta_e, "err_minus": pf.err_minus, "err_plus": pf.err_plus,
                    "sigma": 0.5 * (pf.interval68[1] - pf.interval68[0]), "interval95": list(pf.interval95),
                    "reduced_chi2": pf.reduced_chi2})
    if lens_light:
        row["lens_flux"], row["lens_flux_err"] = lk.lens_flux(f.theta_e, f.sigma_laplace)
    row["wall_s"] = time.time() - t0
    return row


def _summary(rows, model, seed=None):
    from ..inference.rules import at_bracket_edge
    from ..inference.systematics import calibrated_centre, coverage, load_systematic, total_errors

    t = np.array([r["truth"]["theta_e"] for r in rows])
    fits = [r["fits"][model] for r in rows]
    th = np.array([f["theta_e"] for f in fits], float)
    err = np.array([f["err_minus"] if f["theta_e"] > tt else f["err_plus"] for f, tt in zip(fits, t)], float)
    sig = np.array([f["sigma"] for f in fits], float)  # (None in the JSON: no curvature at the range's end)
    pull = (th - t) / sig
    ok = np.isfinite(pull)  # the pulls' moments over the fits that have a curvature sigma
    z = np.abs(th - t) / err
    mis = np.array([max(f["chi2_sigma"], f["near_sigma"]) for f in fits])
    warned = np.array([f["warned"] for f in fits])
    out = {"model": model, "n": int(t.size), "n_no_sigma": int((~ok).sum()),
           "mean_pull": float(pull[ok].mean()) if ok.any() else None,
           "rms_pull": float(np.sqrt(np.mean(pull[ok] ** 2))) if ok.any() else None,
           "mean_abs_pull": float(np.mean(np.abs(pull[ok]))) if ok.any() else None, "coverage68": float(np.mean(z < 1)),
           "coverage95": float(np.mean(z < 1.96)), "mean_reduced_chi2": float(np.mean([f["reduced_chi2"] for f in fits])),
           "significant_misfit": int(np.sum(mis > 3)), "significant_misfit_unwarned": int(np.sum((mis > 3) & ~warned)),
           "mean_wall_s": float(np.mean([f["wall_s"] for f in fits]))}
    sy = load_systematic(model)
    if sy is not None:  # the shipped factors on theta_E's errors: held out where this run's seed was not calibrated on
        e = (np.array([f["err_minus"] for f in fits], float), np.array([f["err_plus"] for f in fits], float))
        c = calibrated_centre(th, *e, sy.shift)  # the intervals' centre
        em, ep = total_errors(*e, sy.scale, sy.floor, c)
        em95, ep95 = total_errors(*e, sy.scale95, sy.floor95, c)
        pull_total = (c - t) / total_errors(sig, sig, sy.scale, sy.floor, c)[0]
        edge = at_bracket_edge(th, *THETA_RANGE)  # warned fits: theta_E ran to the searched range's end
        inside = ~edge & np.isfinite(pull_total)
        # the fits at the range's end give one-sided 95 % limits (runs since they were stored)
        lims = [(f["limit95"], tt) for f, tt, e in zip(fits, t, edge)
                if e and f.get("limit95") and f["limit95"]["theta_e"] is not None
                and np.isfinite(f["limit95"]["theta_e"])]  # (a limit not found is no bound)
        held = sum(1 for lim, tt in lims if (tt < lim["theta_e"]) == (lim["kind"] == "upper"))
        out.update({"systematic_scale": sy.scale, "systematic_scale95": sy.scale95,
                    "systematic_floor": sy.floor, "systematic_floor95": sy.floor95,
                    "mean_pull_total": float(np.mean(pull_total[ok])) if ok.any() else None,
                    "n_at_edge": int(edge.sum()), "n_limits": len(lims), "n_limits_holding": held,
                    "mean_pull_total_inside": float(np.mean(pull_total[inside])) if inside.any() else None,
                    "systematic_seeds": list(sy.seeds), "held_out": seed is not None and seed not in sy.seeds,
                    "coverage68_total": coverage(t, c, em, ep, 1.0),
                    "coverage95_total": coverage(t, c, em95, ep95, 1.96), "systematic_shift": sy.shift})
    fl = [(f["lens_flux"], f["lens_flux_err"], r["truth"]["lens_flux"]) for f, r in zip(fits, rows) if "lens_flux" in f]
    if fl:
        fz = np.array([(a - c) / b for a, b, c in fl])
        out.update({"lens_flux_mean_pull": float(fz.mean()), "lens_flux_within_1sigma": float(np.mean(np.abs(fz) < 1)),
                    "n_lens_light": len(fl)})
        if sy is not None and sy.lens_flux is not None:  # the shipped factors on the flux's error
            iv = [sy.lens_flux.intervals(a, b) | {"true": c} for a, b, c in fl]
            out.update({"lens_flux_coverage68_total": float(np.mean([i["lens_flux_interval68"][0] <= i["true"]
                                                                     <= i["lens_flux_interval68"][1] for i in iv])),
                        "lens_flux_coverage95_total": float(np.mean([i["lens_flux_interval95"][0] <= i["true"]
                                                                     <= i["lens_flux_interval95"][1] for i in iv])),
                        "lens_flux_seeds": list(sy.lens_flux.seeds),
                        "lens_flux_held_out": seed is not None and seed not in sy.lens_flux.seeds})
    return out


def realgal_markdown(rows, quick, seed=None, photons=PHOTONS):
    models = list(rows[0]["fits"])
    S = [_summary(rows, m, seed) for m in models]
    kinds = {"knots" if r["truth"]["galaxy"].startswith("GalSim") else "aegis" for r in rows}
    what = " and ".join(k for k, v in (("HST AEGIS galaxies (F814W, F606W)", "aegis"),
                                       ("GalSim's clumpy RandomKnots galaxies", "knots")) if v in kinds)
    out = ["# Real galaxies: theta_E by source model", "",
           "Written by `nsmass reproduce realgal` (nsmass.studies.realgal; do not edit by hand). Images rendered by "
           f"lenstronomy 1.14, not by nsmass: {what} rotated, flipped and spanning "
           "0.15-0.35\", lensed by theta_E in [0.004, 0.012]\", through 30-m J/H/K PSFs (Marechal Strehl of 193 nm "
           f"RMS + a Moffat halo), {'21x21 (--quick)' if quick else '41x41'} pixels of 4 mas, {photons:.3g} "
           f"galaxy photons, sky {SKY:g} per pixel, half the lenses with {LENS_FLUX:.3g} photons of their own. "
           "Pull = (theta_E - true) / curvature sigma; coverage from the Delta(-2 ln L) = 1 (and 1.96 x) errors.", "",
           "| source model | images | mean pull | rms pull | 68 % coverage | 95 % coverage | mean reduced chi2 "
           "| misfit > 3 sigma (unwarned) | lens flux pull (n) | wall per image [s] |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    def num(v, fmt):
        return "-" if v is None else format(v, fmt)

    for s in S:
        flux = f"{s['lens_flux_mean_pull']:+.2f} ({s['n_lens_light']})" if "n_lens_light" in s else "-"
        bare = f" ({s['n_no_sigma']} without a curvature sigma, left out)" if s.get("n_no_sigma") else ""
        out.append(f"| {s['model']} | {s['n']} | {num(s['mean_pull'], '+.2f')}{bare} | {num(s['rms_pull'], '.2f')} | "
                   f"{s['coverage68']:.0%} | "
                   f"{s['coverage95']:.0%} | {s['mean_reduced_chi2']:.3f} | {s['significant_misfit']} "
                   f"({s['significant_misfit_unwarned']}) | {flux} | {s['mean_wall_s']:.0f} |")
    for s in S:
        if "systematic_scale" in s:
            shift = (f"intervals about theta_E {s['systematic_shift']:+.3f} sigma_stat; "
                     if s.get("systematic_shift") else "")
            out += ["", f"With the shipped systematic factors of {s['model']} (" + shift
                    + (f"sigma_total = hypot(s sigma_stat, f theta_E), s = {s['systematic_scale']:.3f} and "
                       f"f = {s['systematic_floor']:.4f} for the 68 %, {s['systematic_scale95']:.3f} and "
                       f"{s['systematic_floor95']:.4f} for the 95 % interval"
                       if s.get("systematic_floor") or s.get("systematic_floor95") else
                       f"sigma_total = s sigma_stat, s = {s['systematic_scale']:.3f} for the 68 % and "
                       f"{s['systematic_scale95']:.3f} for the 95 % interval")
                    + ", calibrated on seeds "
                    f"{', '.join(map(str, s['systematic_seeds']))}; docs/reproduction/source_systematic.md): 68 % "
                    f"coverage {s['coverage68_total']:.0%}, 95 % coverage {s['coverage95_total']:.0%}, mean pull in "
                    f"sigma_total {num(s['mean_pull_total'], '+.2f')}{' (about the centre)' if shift else ''} ({s['n_at_edge']} fit(s) at the end of the theta_E range, "
                    "warned; without them "
                    + ("-" if s["mean_pull_total_inside"] is None else f"{s['mean_pull_total_inside']:+.2f}")
                    + (f"; their one-sided 95 % limits hold the truth in {s['n_limits_holding']} of {s['n_limits']}"
                       if s.get("n_limits") else "") + ") -- "
                    + ("images held out of the calibration (seed " + str(seed) + ")" if s["held_out"]
                       else "**in-sample**: these images were part of the calibration")]
    for s in S:
        if "lens_flux_coverage68_total" in s:
            out += ["", f"The lens's flux with its shipped factors ({s['model']}; docs/reproduction/source_systematic.md"
                    f", the lens's flux): 68 % coverage {s['lens_flux_coverage68_total']:.0%}, 95 % coverage "
                    f"{s['lens_flux_coverage95_total']:.0%} of {s['n_lens_light']} images with a lens light (with "
                    f"its statistical error {s['lens_flux_within_1sigma']:.0%} within 1 sigma) -- "
                    + ("images held out of the calibration" if s["lens_flux_held_out"]
                       else "**in-sample**: these images were part of the calibration")]
    out += ["", "Per image (theta_E true and fitted [mas], pull):", "",
            "| # | galaxy | band | span [\"] | lens light | true | " + " | ".join(models) + " |",
            "|---|---|---|---|---|---|" + "---|" * len(models)]
    def cell(f, truth):
        s = f["sigma"]
        pull = "no sigma" if s is None or not np.isfinite(s) else f"{(f['theta_e'] - truth) / s:+.1f}"
        return f"{1e3 * f['theta_e']:.2f} ({pull})"

    for r in rows:
        t = r["truth"]
        out.append(f"| {r['index']} | {t['galaxy']} | {t['band']} | {t['span']:.2f} | {'yes' if t['lens_flux'] else 'no'} "
                   f"| {1e3 * t['theta_e']:.2f} | " + " | ".join(cell(r["fits"][m], t["theta_e"]) for m in models) + " |")
    if "auto" in models:
        ch = [r["fits"]["auto"]["chosen"] for r in rows]
        out += ["", "Chosen by the evidence (auto): n_max " + ", ".join(str(c["nmax"]) for c in ch) + "; decay "
                + ", ".join(f"{c['decay']:.2f}" for c in ch), ""]
    return "\n".join(out) + "\n", S


def _figure(rows, models, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for m in models:
        t = np.array([r["truth"]["theta_e"] for r in rows])
        th = np.array([r["fits"][m]["theta_e"] for r in rows])
        sg = np.array([r["fits"][m]["sigma"] for r in rows])
        axes[0].errorbar(1e3 * t, 1e3 * (th - t), 1e3 * sg, fmt="o", ms=3, label=m, alpha=0.7)
        axes[1].hist((th - t) / sg, bins=np.linspace(-6, 6, 25), histtype="step", label=m)
    axes[0].axhline(0, color="k", lw=0.5)
    axes[0].set(xlabel="true theta_E [mas]", ylabel="fitted - true [mas]")
    xs = np.linspace(-6, 6, 200)
    axes[1].plot(xs, len(rows) * 0.5 * np.exp(-xs**2 / 2) / np.sqrt(2 * np.pi), "k:", label="N(0, 1)")
    axes[1].set(xlabel="pull", ylabel="images")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_realgal(out, n=24, seed=0, quick=False, galaxies=None, models=MODELS, progress=True, sources=("aegis",),
                photons=PHOTONS):
    """Draw and fit ``n`` images (resuming from ``out/realgal.jsonl``, or from the rows of a
    finished run's ``out/realgal.json``) from the source sets ``sources`` (:data:`SOURCE_SETS`)
    with ``photons`` galaxy photons each (the default keeps the calibration's set-up);
    write the tables (with the shipped calibration: a retabulation where every image is done)."""
    bad = [v for v in sources if v not in SOURCE_SETS]
    if bad or not sources:
        raise InputError(f"unknown source set(s) {', '.join(bad) or '(none)'}: choose from {', '.join(SOURCE_SETS)}")
    if not (np.isfinite(photons) and photons > 0):
        raise InputError(f"the galaxy's photons must be > 0, got {photons!r}")
    from tqdm.auto import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    galaxies = Path(galaxies)
    if "aegis" in sources and not (galaxies / "AEGIS_F814w_catalog.fits").exists():
        raise InputError(f"the real galaxies are not in {galaxies} (AEGIS_F814w_catalog.fits): give --shared")
    log = out / "realgal.jsonl"
    key = {"seed": seed, "quick": bool(quick), "models": list(models)}
    if tuple(sources) != ("aegis",):  # (runs of the AEGIS stamps alone keep their earlier key)
        key["sources"] = list(sources)
    if photons != PHOTONS:  # (and runs at the default photons theirs)
        key["photons"] = float(photons)
    rows, table = [], out / "realgal.json"
    if log.exists():
        lines = [json.loads(s) for s in log.read_text().splitlines() if s.strip()]
        if lines and lines[0] != key:
            raise InputError(f"{log} holds another study ({lines[0]}): give another --out or remove it")
        rows = lines[1:]
    elif table.exists():  # a finished run kept without its log (docs/reproduction): its rows, retabulated
        j = json.loads(table.read_text())
        held = {k: j.get(k) for k in key}
        if held != key:
            raise InputError(f"{table} holds another study ({held}): give another --out or remove it")
        rows = j["rows"]
    done = {r["index"] for r in rows}
    for i in tqdm(range(n), disable=not progress, desc="realgal", unit="image"):
        if i in done:
            continue
        data, truth = draw_image(i, seed, galaxies, quick, sources, photons)
        rows.append({"index": i, "truth": truth, "fits": {m: fit_image(data, truth, m) for m in models}})
        atomic_write_text(log, "\n".join(json.dumps(x) for x in [key] + rows) + "\n")
    rows = sorted((r for r in rows if r["index"] < n), key=lambda r: r["index"])
    md, summary = realgal_markdown(rows, quick, seed, photons)
    atomic_write_text(out / "realgal.md", md)
    write_json(out / "realgal.json", {"summary": summary, "rows": rows, **key})
    _figure(rows, list(models), out / "realgal.png")
    return summary
