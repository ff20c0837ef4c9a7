"""The scan pipeline: theta_E on one or several frames, from the source choice to the refit,
the misfit, the lens's flux and the calibrated systematic -- what ``nsmass scan`` runs, as
one function (:func:`scan_frames`) that studies and users call as the command does.

The frames (with their PSFs) and each frame's lens geometry are the inputs (the command reads
them from FITS and from the lens flags); :class:`ScanOptions` holds the rest, with the
command's flag names.  The result is the command's JSON (``scan --json``'s contract keys);
messages the command prints on stderr go to ``say``; warnings are in ``out["warnings"]``.
"""

import math
from dataclasses import dataclass, fields

import numpy as np

from ..errors import InputError, MemoryBudgetError
from ..model.psf_sampling import coarsest_sampling
from ..model.shapelets import PAPER_NMAX, ShapeletBasis
from .beta import refregier_beta
from .fit import LensLikelihood, chi2_sigma
from .joint import JointLikelihood, register_frames
from .local_source import fit_with_patch
from .pixel_source import STRENGTH_BOUNDS, STRIDE, fit_pixels
from .source import DECAY_BOUNDS, SOURCES, choose_source, refine_choice
from .systematics import load_systematic

__all__ = ["ScanOptions", "scan", "scan_frames", "theta_grid", "check_source_options", "paper_basis", "PAPER_NMAX"]

NEGATIVE_FLUX_SIGMA = 3.0  # a lens flux this many sigma below 0 is warned


@dataclass
class ScanOptions:
    """``nsmass scan``'s settings, by its flags' names (``nsmass scan --help``)."""

    source: str = "auto"
    method: str = "auto"
    lens_light: str = "none"
    nmax: int = None
    beta: float = None
    basis: str = None
    prior_sigma: float = None
    beta_range: tuple = None
    decay_range: tuple = None
    mesh_stride: int = None
    regularisation: str = None
    regularisation_range: tuple = None
    registration_err_mas: float = None
    bias_check: bool = False
    psf_sampling: str = "coarsest"
    progress: bool = True

    def __post_init__(self):
        if self.source not in SOURCES:
            raise InputError(f"unknown source model {self.source!r}: choose from {', '.join(SOURCES)}")

    @classmethod
    def from_args(cls, a):
        """From the command's parsed flags."""
        kw = {f.name: getattr(a, f.name) for f in fields(cls) if f.name != "progress" and hasattr(a, f.name)}
        return cls(**kw, progress=not getattr(a, "no_progress", False))


def paper_basis(o, grid):
    """The paper's flat-prior set (``--source shapelets``): ``--beta`` (default the Refregier
    rule sqrt(pixel x field) to 1 significant figure), ``--nmax`` (default :data:`PAPER_NMAX`), ``--basis``
    (default square)."""
    beta = o.beta if o.beta is not None else refregier_beta(grid.pixscale, max(grid.field), sig=1)
    return ShapeletBasis(beta, PAPER_NMAX if o.nmax is None else o.nmax, o.basis or "square")


def scan(image, lens_pix, grid, **options):
    """theta_E of one FITS image (nsmass layout) with the lens at ``lens_pix`` [pixels from the
    central pixel] on ``grid`` = ``(lo, hi, n)`` [arcsec]: ``nsmass scan IMAGE --lens-pix X Y
    --grid LO HI N --json``'s dict; ``options``: :class:`ScanOptions`' fields (``source``,
    ``lens_light``, ...)."""
    from ..observation.epochs import FrameGeometry
    from ..observation.io import read_fits

    lo, hi, n = theta_grid(grid, "grid")
    data = read_fits(image)
    x, y = (float(v) for v in lens_pix)
    return scan_frames([data], [FrameGeometry((x, y), data.grid.contains(x, y))], np.linspace(lo, hi, n),
                       ScanOptions(**options), names=[str(image)])


def theta_grid(values, name="--grid"):
    """A theta_E grid ``(lo, hi, n)`` checked: 0 < lo < hi [arcsec] and an integer n >= 2
    (``name``: the flag or argument, in the message)."""
    lo, hi, n = values
    if not (0 < lo < hi):
        raise InputError(f"{name} needs 0 < LO < HI arcsec, got {lo:g} {hi:g}")
    if n != int(n) or n < 2:
        raise InputError(f"{name} N must be an integer >= 2, got {n:g}")
    return float(lo), float(hi), int(n)


def scan_frames(frames, geo, thetas, options=None, *, names=None, lens_attrs=None, moves_lens=False, say=None):
    """theta_E on ``frames`` (:class:`~nsmass.observation.exposure.ImageData`, their PSFs
    attached), each with its lens geometry ``geo`` (:class:`~nsmass.observation.epochs.FrameGeometry`),
    on the grid ``thetas`` [arcsec] and about it: the command's JSON dict (see the module
    docstring).  ``names``: the frames' names in messages (default ``frame 1..F``);
    ``lens_attrs``: the lens's record for the JSON's ``lens``; ``moves_lens``: whether the
    lens, placed from the sky, moves with a frame's registration offset; ``say``: where the
    command's stderr lines go (default: nowhere)."""
    o = ScanOptions() if options is None else options
    say = say or (lambda msg: None)
    thetas = np.asarray(thetas, float)
    lo, hi, n = float(thetas[0]), float(thetas[-1]), len(thetas)
    names = list(names) if names is not None else [f"frame {k + 1}" for k in range(len(frames))]
    psf_sampling = None
    if o.psf_sampling == "coarsest":
        frames, psf_sampling = _coarsest_psfs(frames, names, say)
    method = o.method
    lens_light = None if o.lens_light == "none" else o.lens_light
    several = len(frames) > 1
    if o.source == "patch" and several:
        raise InputError("--source patch fits one frame: give one image, or --source auto for several")
    registration = None
    if o.registration_err_mas and not several:
        raise InputError("--registration-err-mas needs several frames (frame 1 is the reference)")
    check_source_options(o, several)
    if o.source == "pixels":
        return _scan_pixels(o, frames[0], names[0], geo[0], lens_attrs, thetas, lens_light, psf_sampling, say)
    b, prior_sigma, source = _source_model(o, frames, geo, lo, hi, lens_light, say)

    def build(b, prior_sigma):
        if several:
            return JointLikelihood.from_exposures(frames, b, [g.lens_pix for g in geo],
                                                  source_offsets=[g.source_offset for g in geo],
                                                  lens_light=lens_light, prior_sigma=prior_sigma, method=method,
                                                  theta_e_max=hi)
        return LensLikelihood(frames[0], b, geo[0].lens_pix, prior_sigma=prior_sigma, method=method, theta_e_max=hi,
                              lens_light=lens_light)

    lk = build(b, prior_sigma)
    if source is not None:  # the prior again at the fitted theta_E; refit if it moved
        neg2lnl, chi2 = lk.scan(thetas, progress=o.progress)
        t_fit = lk.best_fit(lo, hi, grid=(thetas, neg2lnl), progress=o.progress, locate=True)
        source, moved = _refine_source(o, source, frames, geo, t_fit, lens_light, say, lk)
        if moved:
            lk = build(source.basis, source.prior_sigma)
        else:  # (the located fit's values are reused: only the errors cost builds)
            best = lk.best_fit(lo, hi, grid=(thetas, neg2lnl), progress=o.progress)
    if several and o.registration_err_mas:
        lk, registration = _register(o, lk, frames, moves_lens, lo, hi, say)
    if source is None or moved or registration is not None:
        neg2lnl, chi2 = lk.scan(thetas, progress=o.progress)
        best = lk.best_fit(lo, hi, grid=(thetas, neg2lnl), progress=o.progress)
    b = lk.basis
    first = lk.frames[0] if several else lk
    problems = best.problems()
    misfit = None
    if not several and np.isfinite(best.theta_e):
        try:
            misfit = lk.misfit(best)
            problems += lk.misfit_problems(misfit)
        except MemoryBudgetError as exc:
            misfit = {"skipped": str(exc)}
    if source is not None:
        problems += [f"source model: {w}" for w in source.warnings]
    fluxes = []
    for k, g in enumerate(geo):
        if lens_light is None or not g.on_frame:
            fluxes.append((None, None))
        elif several:
            fluxes.append(lk.lens_flux(best.theta_e, k, best.sigma_laplace))
        else:
            fluxes.append(lk.lens_flux(best.theta_e, best.sigma_laplace))
    flux, flux_err = fluxes[0]
    for name, (fx, fe) in zip(names, fluxes):
        if fx is not None and fe is not None and fe > 0 and fx < -NEGATIVE_FLUX_SIGMA * fe:
            problems.append(f"{name + ': ' if several else ''}the lens's light comes out negative, {fx:.1f} +- "
                            f"{fe:.1f} photons ({fx / fe:.1f} sigma): light cannot be negative, so the model lacks "
                            "something at the lens (the source's structure, the PSF, the lens position)")
    for name, g, f in zip(names, geo, frames):
        if g.on_frame and g.lens_err_mas is not None and max(g.lens_err_mas) > 0.1 * 1e3 * f.pixscale:
            problems.append(f"{name}: the lens position is uncertain by ({g.lens_err_mas[0]:.2g}, "
                            f"{g.lens_err_mas[1]:.2g}) mas = {max(g.lens_err_mas) / (1e3 * f.pixscale):.2g} pixels, "
                            "which the scan (lens fixed) does not include: use nsmass sample, which samples it")
    check = None
    if o.bias_check and np.isfinite(best.theta_e):
        refit = lk.noise_free_refit(best.theta_e, lo, hi)
        shift = refit.theta_e - best.theta_e
        sig = best.sigma_laplace
        check = {"theta_e_refit": refit.theta_e, "bias": shift,
                 "bias_sigma": shift / sig if np.isfinite(sig) and sig > 0 else None}
        if check["bias_sigma"] is not None and abs(check["bias_sigma"]) > 0.25:
            problems.append(f"the estimator is biased here: a noise-free image of the best-fit model refits at "
                            f"theta_E = {refit.theta_e:.6g}\" ({shift:+.3g}\", {check['bias_sigma']:+.2f} sigma; the "
                            "marginal likelihood's Occam term, large where the PSF blurs the lensing signal): "
                            "theta_E is likely high by at least this much (docs/reproduction/telescope.md)")
    i_min = int(np.argmin(neg2lnl))
    if i_min in (0, n - 1) and not best.at_edge:
        problems.append(f"the scanned curve is lowest at its end point theta_E = {thetas[i_min]:.6g}\": "
                        "the grid may not contain the minimum")
    psf = frames[0].psf
    patch = None
    if o.source == "patch" and np.isfinite(best.theta_e):
        patch, best_patch = _patch_fit(frames[0], geo[0].lens_pix, source, best, lo, hi, lens_light, say)
        problems += [f"source patch: {w}" for w in patch["warnings"]]
    systematic, total = _source_systematic(source if o.source == "auto" else None, best, frames, flux, flux_err)
    if systematic is not None and systematic.get("snr_problem"):
        problems.append(f"source systematic: {systematic['snr_problem']}")
    out = {"theta_e": thetas.tolist(), "neg2lnl": neg2lnl.tolist(), "chi2": chi2.tolist(),
           "best": {"theta_e": best.theta_e, "err_minus": best.err_minus, "err_plus": best.err_plus,
                    "neg2lnl": best.neg2lnl, "chi2": best.chi2, "dof": best.dof,
                    "sigma_laplace": best.sigma_laplace, "reduced_chi2": best.reduced_chi2,
                    "chi2_sigma": best.chi2_sigma,
                    "at_grid_edge": best.at_edge, "limit95": best.limit_dict(),
                    "lens_flux": flux, "lens_flux_err": flux_err, **total},
           "lens_pix": list(geo[0].lens_pix), "lens_radec": None if geo[0].lens_radec is None else list(geo[0].lens_radec),
           "beta": b.beta, "nmax": b.n_max, "basis": b.kind,
           "source": {"source": "shapelets", "prior_sigma": o.prior_sigma} if source is None else source.to_dict(),
           "misfit": misfit, "source_systematic": systematic, "patch": patch,
           "method": first.method, "method_reason": first.method_reason,
           "psf": None if psf is None else psf.name, "lens_light": o.lens_light,
           "bias_check": check, "psf_sampling": psf_sampling,
           "frames": [{"image": name, **g.to_dict(), "psf": None if f.psf is None else f.psf.name,
                       "lens_flux": fl[0], "lens_flux_err": fl[1]}
                      for name, g, f, fl in zip(names, geo, frames, fluxes)],
           "lens": lens_attrs,
           "registration": registration, "grid_dof": lk.dof,
           "warnings": problems}
    if patch is not None:  # best: theta_E and its intervals from the patch's posterior; the shapelets' kept
        out["best"].update(best_patch)
    return out


PIXEL_FLAGS = (("mesh_stride", "--mesh-stride"), ("regularisation", "--regularisation"),
               ("regularisation_range", "--regularisation-range"))
SHAPELET_FLAGS = (("nmax", "--nmax"), ("beta", "--beta"), ("basis", "--basis"), ("prior_sigma", "--coef-sigma"),
                  ("beta_range", "--beta-range"), ("decay_range", "--decay-range"))


def _decay_range(o):
    return tuple(o.decay_range) if o.decay_range is not None else DECAY_BOUNDS


def check_source_options(o, several):
    """Each source model's flags with that model only (none is dropped unsaid)."""
    if o.source == "shapelets":
        given = [flag for dest, flag in (("beta_range", "--beta-range"), ("decay_range", "--decay-range"))
                 if getattr(o, dest) is not None]
        if given:
            raise InputError(f"{', '.join(given)} bound the evidence's search of --source auto (or patch); "
                             "--source shapelets takes --beta and --nmax as given: drop them, or give --source auto")
    if o.source != "pixels":
        given = [flag for dest, flag in PIXEL_FLAGS if getattr(o, dest) is not None]
        if given:
            raise InputError(f"{', '.join(given)} set the pixelated source: give --source pixels with them, or drop "
                             "them")
        return
    if several:
        raise InputError("--source pixels fits one frame: give one image, or --source auto for several")
    given = [flag for dest, flag in SHAPELET_FLAGS if getattr(o, dest) is not None]
    if given:
        raise InputError(f"--source pixels has no shapelets: drop {', '.join(given)} (the mesh is set by --mesh-stride, "
                         "its prior by --regularisation and --regularisation-range)")
    if o.method != "auto":
        raise InputError("--method chooses the shapelets' likelihood path; --source pixels has its own: drop it")
    if o.bias_check:
        raise InputError("--bias-check refits the shapelets' best-fit model: it is not made for --source pixels")


def _scan_pixels(o, data, name, geo, lens_attrs, thetas, lens_light, psf_sampling, say):
    """``scan --source pixels``: theta_E's evidence posterior with a pixelated source
    (:func:`~nsmass.inference.pixel_source.fit_pixels`) on the scan's grid, written with the
    keys of every scan (``neg2lnl``/``chi2`` on the grid: -2 ln Z and the residual chi^2 there,
    the hyperparameters maximised at each point) and the fit's own in ``pixels``."""
    lo, hi = float(thetas[0]), float(thetas[-1])
    if len(thetas) < 3:
        raise InputError("--source pixels needs a --grid of at least 3 points (its posterior's coarse search)")
    f = fit_pixels(data, geo.lens_pix, (lo, hi), lens_light=lens_light, grid=thetas,
                   stride=o.mesh_stride or STRIDE, regularisation=o.regularisation or "auto",
                   strength_bounds=tuple(o.regularisation_range or STRENGTH_BOUNDS), progress=o.progress)
    pix = f.to_dict()
    say(f"nsmass scan: source: a pixelated source plane ({f.mesh.size} mesh vertices, {f.regularisation} "
        f"regularisation of strength {f.strength:.3g}, -2 ln Z = {f.neg2lnz:.2f}; "
        + ", ".join(f"{k} {v:.2f}" for k, v in f.candidates.items()) + " at the range's middle)")
    problems = list(f.warnings)
    problems.append("the pixelated source's intervals are statistical: its systematic is not calibrated yet "
                    "(docs/source_model.md)")
    best = {"theta_e": f.theta_e, "err_minus": pix["err_minus"], "err_plus": pix["err_plus"], "neg2lnl": f.neg2lnz,
            "chi2": f.chi2, "dof": f.dof, "sigma_laplace": f.sigma_curvature, "reduced_chi2": f.reduced_chi2,
            "chi2_sigma": chi2_sigma(f.chi2, f.dof), "at_grid_edge": f.at_end, "limit95": f.limit95,
            "lens_flux": f.lens_flux, "lens_flux_err": f.lens_flux_err, "interval68": pix["interval68"],
            "interval95": pix["interval95"], "source": "pixels"}
    out = {"theta_e": thetas.tolist(), "neg2lnl": f.scan_neg2lnz.tolist(), "chi2": f.scan_chi2.tolist(),
           "best": best, "lens_pix": list(geo.lens_pix),
           "lens_radec": None if geo.lens_radec is None else list(geo.lens_radec),
           "beta": None, "nmax": None, "basis": None,
           "source": {k: v for k, v in pix.items() if k not in ("grid", "neg2lnz_grid")},
           "misfit": f.misfit, "source_systematic": None, "patch": None, "pixels": pix,
           "method": "pixels", "method_reason": "--source pixels: the mesh design through the telescope",
           "psf": None if data.psf is None else data.psf.name, "lens_light": o.lens_light, "bias_check": None,
           "psf_sampling": psf_sampling,
           "frames": [{"image": name, **geo.to_dict(), "psf": None if data.psf is None else data.psf.name,
                       "lens_flux": f.lens_flux, "lens_flux_err": f.lens_flux_err}],
           "lens": lens_attrs, "registration": None, "grid_dof": f.dof,
           "warnings": problems}
    return out


def _coarsest_psfs(frames, names, say):
    """Each frame's optical PSF at the coarsest sampling that keeps it
    (:func:`~nsmass.model.psf_sampling.coarsest_sampling`), said on stderr when resampled."""
    out, infos = [], []
    for name, f in zip(names, frames):
        psf, info = coarsest_sampling(f.psf, f.pixscale)
        infos.append(info)
        if info is not None and info["scale"] != info["given_scale"]:
            say(f"nsmass scan: {name}: PSF resampled from {1e3 * info['given_scale']:.3g} to {1e3 * info['scale']:.3g} "
                f"mas cells ({info['rule']}: point-source image within "
                f"{info['tried'][-1]['epsf_max_diff']:.1%}); --psf-sampling given keeps it")
        out.append(f.with_psf(psf))
    return out, (None if all(i is None for i in infos) else infos)


def _patch_fit(data, lens_pix, source, best, lo, hi, lens_light, say):
    """``scan --source patch``: the evidence's shapelets plus a local GP patch about the lens
    (:func:`~nsmass.inference.local_source.fit_with_patch`), piloted at the shapelets' best
    fit.  Returns ``(the JSON's 'patch', the keys of 'best' it replaces)``."""
    f = fit_with_patch(data, lens_pix, source.basis, source.prior, best.theta_e, (lo, hi), lens_light=lens_light)
    say(f"nsmass scan: source: plus a local patch ({f.patch.n} x {f.patch.n} B-spline nodes of "
        f"{1e3 * f.patch.h:.3g} mas about the lens, Matern-3/2 prior): sigma = {f.sigma:.3g}, ell = "
        f"{1e3 * f.ell:.3g} mas, evidence gain {f.evidence_gain:.1f} in -2 ln Z")
    d = f.to_dict()
    d["shapelets_best"] = {"theta_e": best.theta_e, "err_minus": best.err_minus, "err_plus": best.err_plus}
    keys = {"theta_e": f.theta_e, "err_minus": f.err_minus, "err_plus": f.err_plus,
            "interval68": list(f.interval68), "interval95": list(f.interval95), "source": "shapelets+patch"}
    return d, keys


def _source_systematic(source, best, frames, flux=None, flux_err=None):
    """``(the shipped factors' dict or None, the best fit's total-error keys)`` for an
    evidence-chosen source (:mod:`nsmass.inference.systematics`); none for the paper's set.
    The dict also holds the frames' S/N (``snr``: each frame's total-flux S/N added in
    quadrature) and, when it lies outside the calibration's S/N range by more than its margin, the warning
    (``snr_problem``).  With a fitted lens light (``flux +- flux_err``) the keys gain its
    calibrated interval (``lens_flux_calibrated``, ``lens_flux_err_total``,
    ``lens_flux_interval68/95``) where the factors hold one."""
    sy = None if source is None else load_systematic("auto")
    if sy is None or not np.isfinite(best.theta_e):
        return None, {}
    if best.at_edge:  # a bound (best.limit95), not a measurement: no two-sided interval
        return sy.for_frames(frames), {k: None for k in ("theta_e_calibrated", "err_minus_total", "err_plus_total",
                                                          "interval68", "interval95")}
    total = sy.intervals(best.theta_e, best.err_minus, best.err_plus)
    if sy.lens_flux is not None and flux is not None and flux_err is not None and np.isfinite(flux_err) \
            and flux_err > 0:
        total |= sy.lens_flux.intervals(flux, flux_err)
    return sy.for_frames(frames), total


def _source_model(o, frames, geo, lo, hi, lens_light, say):
    """``(basis, prior_sigma, SourceChoice or None)``: the paper's flat-prior shapelets
    (``--source shapelets``), or the evidence's choice at the geometric middle of the grid on
    the first frame that holds the lens (``--source auto``, reported on stderr)."""
    if o.source == "shapelets":
        return paper_basis(o, frames[0].grid), o.prior_sigma, None
    if o.prior_sigma is not None:
        raise InputError("--coef-sigma sets one width for every coefficient by hand, while --source auto chooses "
                         "the prior by the evidence: give --source shapelets with --coef-sigma, or drop it")
    k = next(i for i, g in enumerate(geo) if g.on_frame)
    ch = choose_source(frames[k], geo[k].lens_pix, math.sqrt(lo * hi), lens_light=lens_light, n_max=o.nmax,
                       beta=o.beta, beta_bounds=o.beta_range, decay_bounds=_decay_range(o),
                       kind=o.basis or "triangular", theta_range=(lo, hi), progress=o.progress)
    say(f"nsmass scan: source: {ch.summary()}" + (f" (on frame {k + 1})" if len(frames) > 1 else ""))
    return ch.basis, ch.prior_sigma, ch


def _refine_source(o, ch, frames, geo, theta_e, lens_light, say, lk=None):
    """The evidence's prior again at the fitted ``theta_e`` (basis held):
    ``(choice, moved)`` (:func:`~nsmass.inference.source.refine_choice`), said on stderr when
    it moved."""
    k = next(i for i, g in enumerate(geo) if g.on_frame)
    new, moved = refine_choice(ch, frames[k], geo[k].lens_pix, theta_e, lens_light=lens_light,
                               beta_bounds=o.beta_range, decay_bounds=_decay_range(o),
                               likelihood=lk if len(frames) == 1 else None)
    if moved:
        say(f"nsmass scan: source: at the fitted theta_E = {theta_e:.5g}\" the prior is amplitude "
            f"{new.prior.amplitude:.3g}, decay {new.prior.decay:.3g}: refitted")
    return new, moved


def _register(o, lk, frames, moves, lo, hi, say):
    """``scan A B ... --registration-err-mas S``: frames 2..F's registration offsets fitted
    (:func:`~nsmass.inference.joint.register_frames`); the joint fit rebuilt at them."""
    sig = [o.registration_err_mas / (1e3 * f.pixscale) for f in frames[1:]]
    say(f"registration: fitting frames 2..{len(frames)}'s offsets from frame 1 (prior sd "
        f"{o.registration_err_mas:g} mas per axis" + ("; the lens, placed from the sky, moves with its frame)"
                                                       if moves else ")"))
    lk, r, info = register_frames(lk, sig, lo, hi, moves_lens=moves)
    before = info["registered_fit"]
    for k, (rk, ek) in enumerate(zip(r, info["offsets_err"]), 2):
        say(f"registration: frame {k} offset ({rk[0]:+.4f} +- {ek[0]:.4f}, {rk[1]:+.4f} +- {ek[1]:.4f}) pixels")
    return lk, {"sigma_mas": o.registration_err_mas, "sigma_pix": sig, "moves_lens": moves,
                "offsets_pix": r.tolist(), "offsets_err_pix": info["offsets_err"].tolist(),
                "theta_e_registered": before.theta_e, "sigma_laplace_registered": before.sigma_laplace,
                "sigma_theta_e_marginal": info["sigma_theta_e"]}
