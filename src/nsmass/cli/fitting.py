"""``simulate``, ``scan``, ``mc``, ``beta``, ``reproduce``, ``demo``: one image or one
Monte-Carlo campaign at a fixed lens position."""

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import InputError, NsmassError
from .options import (PAPER, add_basis_args, add_campaign_light_args, add_lens_position_args, add_psf_args, add_registration_arg, add_sim_args,
                      basis, check_distinct_frames, check_output_dir, check_output_file, finite_float, grid_spec,
                      lens_geometry, lens_moves_with_frame, lens_offset, nonneg_float, positive_float, positive_int, print_json, psf_from_args, psf_preset, seed_int, sim_config, warn)
from .vocabulary import alias, canonical


class Interrupted(NsmassError):
    """Ctrl-C during a long run; the message says what was kept."""

    exit_code = 130


# --------------------------------------------------------------------------- simulate
def telescope(a, cfg):
    """``(config, fit PSF, simulator PSF)`` from the PSF flags: a preset is rendered by the
    simulator at its own sub-pixel scale (ray tracing on >= 5x5 sub-pixels) and handed to
    the fit at pixscale/--psf-oversample; a file PSF is simulated at its own sampling."""
    fit_psf = psf_from_args(a, cfg.grid.pixscale)
    preset = psf_preset(a)
    sim_psf = preset or fit_psf
    given = getattr(a, "supersample", None)
    if preset is not None and given is None:
        cfg = replace(cfg, supersample=5)
    elif fit_psf is not None and preset is None:
        k = fit_psf.oversampling(cfg.grid.pixscale)
        if given is not None and given != k:
            raise InputError(f"--supersample {given}: a PSF file is simulated at its own sampling, {k} sub-pixels "
                             f"per pixel here (PSFSCALE {fit_psf.scale:g}\"); drop --supersample or resample the PSF")
        cfg = replace(cfg, supersample=k)
        if np.any(fit_psf.kernel < 0):
            raise InputError(f"the PSF {a.psf} has {int(np.sum(fit_psf.kernel < 0))} negative pixel(s): the "
                             "simulator renders light with it and a negative photon rate is not light; clip it at 0")
    if fit_psf is not None:
        from ..model.instrument import Instrument

        Instrument(cfg.grid, fit_psf)  # refuses a PSF the image cannot represent, before simulating
    return cfg, fit_psf, sim_psf


def _sky_header(a, cfg):
    """``(WCS or None, Time or None)`` from ``--radec/--pa-deg/--date-obs``, checked before simulating."""
    from ..observation.sky import parse_radec, simple_wcs

    wcs = epoch = None
    if a.radec is not None:
        c = parse_radec(*a.radec)
        wcs = simple_wcs(cfg.grid.shape, cfg.grid.pixscale, c.ra.deg, c.dec.deg, a.pa_deg)
    if a.date_obs is not None:
        from .vocabulary import parse_epoch

        epoch = parse_epoch(a.date_obs, "--date-obs")
    return wcs, epoch


def cmd_simulate(a):
    from ..observation.io import write_fits
    from ..model.simulate import simulate

    check_output_file(a.out, inputs=[("--psf", getattr(a, "psf", None))])
    cfg, fit_psf, sim_psf = telescope(a, sim_config(a))
    wcs, epoch = _sky_header(a, cfg)
    obs = simulate(cfg, a.seed, variance=a.variance, psf=sim_psf)
    if a.variance == "data":
        n_zero = int(np.sum(np.asarray(obs["raw"]) <= 0))
        if n_zero:
            raise InputError(f"{n_zero} pixel(s) received zero counts, so VARIANCE = raw counts would be 0 there "
                             "(an infinite weight): use --variance model, or more --photons / --sky-ratio")
    truth = {"TRUE_TE": cfg.theta_e, "LENS_X": cfg.lens_pix[0], "LENS_Y": cfg.lens_pix[1], "PHOTONS": cfg.photons,
             "SKYRATIO": cfg.sky_ratio, "SKYPIX": float(cfg.sky_per_pixel), "R_E": cfg.source.r_e,
             "R_C": cfg.source.r_c, "SOURCE": cfg.source.kind, "SUPERSMP": cfg.supersample,
             "VARMODEL": a.variance, "SEED": a.seed, "LENSFLUX": cfg.lens_flux}
    if a.filter is not None:
        truth["FILTER"] = a.filter
    write_fits(a.out, obs["image"], obs["variance"], cfg.grid.pixscale, truth=truth, psf=fit_psf, wcs=wcs,
               epoch=epoch)
    print(f"wrote {a.out}: {cfg.grid.nx}x{cfg.grid.ny} pixels of {cfg.grid.pixscale}\", theta_E={cfg.theta_e}\", "
          f"lens at ({cfg.lens_pix[0]:g}, {cfg.lens_pix[1]:g}) pix, {cfg.photons:.3g} galaxy photons, "
          f"sky {cfg.sky_per_pixel:.1f}/pixel" + (f", lens light {cfg.lens_flux:.3g} photons" if cfg.lens_flux else ""),
          file=sys.stderr)


# --------------------------------------------------------------------------- scan
def _frame_psfs(a, frames, names):
    """Each frame with the PSF the fit uses: ``--psf``/preset for all (refused across bands),
    else the frame's own PSF extension."""
    if getattr(a, "psf", None) or getattr(a, "psf_preset", None):
        bands = {n: f.meta.get("FILTER") for n, f in zip(names, frames) if f.meta.get("FILTER") is not None}
        if len(set(bands.values())) > 1:
            raise InputError("one --psf for frames of different bands (" + ", ".join(f"{n}: {b}" for n, b in
                             bands.items()) + "): give each frame its own PSF extension instead")
    return [f.with_psf(psf_from_args(a, f.pixscale, f.psf)) for f in frames]


def cmd_scan(a):
    from ..inference.pipeline import ScanOptions, scan_frames
    from ..observation.io import read_fits

    lo, hi, n = grid_spec(a.grid)
    check_output_file(a.plot, "--plot", inputs=[("image", p) for p in a.image] + [("--psf", a.psf)])
    check_distinct_frames(a.image)
    names = [str(p) for p in a.image]
    frames = _frame_psfs(a, [read_fits(p) for p in a.image], names)
    options = ScanOptions.from_args(a)
    several = len(frames) > 1
    if several:
        geo, lens = lens_geometry(a, frames, names)
    else:
        _, _, g, lens = lens_offset(a, frames[0], names[0])
        geo = [g]
    thetas = np.linspace(lo, hi, n)
    out = scan_frames(frames, geo, thetas, options, names=names,
                      lens_attrs=lens.to_attrs() if hasattr(lens, "to_attrs") else None,
                      moves_lens=several and lens_moves_with_frame(lens), say=lambda m: print(m, file=sys.stderr))
    for p in out["warnings"]:
        warn("scan", p)
    if a.plot:
        from ..plots import plot_chi2_curve

        plot_chi2_curve(thetas, np.asarray(out["neg2lnl"]), np.asarray(out["chi2"]), out["grid_dof"], a.plot,
                        theta_true=frames[0].meta.get("TRUE_TE"), best=out["best"]["theta_e"])
    if a.json:
        print_json(out)
    else:
        _print_scan(out, names)


def _print_scan(out, names):
    """``scan``'s text output, from its JSON."""
    from ..inference.fit import limit_text

    b, several = out["best"], len(names) > 1
    pixels = out["method"] == "pixels"
    print(f"{'theta_E[arcsec]':>16} {'-2lnZ' if pixels else '-2lnL':>14} {'chi2':>14} {'chi2/dof':>9}")
    for t, v, c in zip(out["theta_e"], out["neg2lnl"], out["chi2"]):
        print(f"{t:16.6f} {v:14.3f} {c:14.3f} {c / out['grid_dof']:9.4f}")
    if pixels:
        if b["interval95"] is not None:
            print(f"best theta_E = {b['theta_e']:.6f} -{b['err_minus']:.6f} +{b['err_plus']:.6f} arcsec (the evidence "
                  f"posterior's mode and 68 % interval; 95 % [{b['interval95'][0]:.6f}, {b['interval95'][1]:.6f}]); "
                  f"chi2 = {b['chi2']:.1f}, dof = {b['dof']:.6g}, chi2/dof = {b['reduced_chi2']:.4f}")
        else:
            lim = limit_text(b["limit95"], ".6f", " arcsec")
            print(f"theta_E at the range's end {b['theta_e']:.6f}: no measurement; {lim}")
        if b["lens_flux"] is not None:
            print(f"lens light: {b['lens_flux']:.1f} +- {b['lens_flux_err']:.1f} photons (at the best theta_E)")
        return
    sh = (out["patch"] or {}).get("shapelets_best") or b  # (with the patch, best's theta_E is the patch's)
    lim = limit_text(b["limit95"], ".6f", " arcsec")
    print(f"best theta_E = {sh['theta_e']:.6f} -{sh['err_minus']:.6f} +{sh['err_plus']:.6f} arcsec "
          f"(curvature sigma {b['sigma_laplace']:.6f}); chi2 = {b['chi2']:.1f}, dof = {b['dof']:.6g}, "
          f"chi2/dof = {b['reduced_chi2']:.4f}" + ("  [AT THE GRID EDGE]" if b["at_grid_edge"] else "")
          + (f"; {lim}" if lim else "") + (f"; {len(names)} frames fitted together" if several else ""))
    patch, systematic, registration, check = out["patch"], out["source_systematic"], out["registration"], \
        out["bias_check"]
    if patch is not None:
        print(f"with the local patch: theta_E = {patch['theta_e']:.6f} -{patch['err_minus']:.6f} "
              f"+{patch['err_plus']:.6f} arcsec; 95 % interval [{patch['interval95'][0]:.6f}, "
              f"{patch['interval95'][1]:.6f}] (evidence gain {patch['evidence_gain']:.1f} in -2 ln Z)")
    if b.get("interval95") is not None and systematic is not None and patch is None:
        from ..inference.systematics import from_dict

        print(f"with the source model's systematic ({from_dict('auto', systematic).describe()}; calibrated on "
              f"{systematic['n_images']} real galaxies): theta_E = {b['theta_e_calibrated']:.6f} "
              f"-{b['err_minus_total']:.6f} +{b['err_plus_total']:.6f} arcsec; 95 % interval "
              f"[{b['interval95'][0]:.6f}, {b['interval95'][1]:.6f}]")
    for name, fr in zip(names, out["frames"]):
        if fr["lens_flux"] is not None:
            print(f"lens light{f' in {name}' if several else ''}: {fr['lens_flux']:.1f} +- {fr['lens_flux_err']:.1f} "
                  "photons (theta_E's error included)")
    if "lens_flux_calibrated" in b:
        lf = systematic["lens_flux"]
        print(f"lens light with the source model's systematic (centred on the flux {lf['shift']:+.3g} sigma; "
              f"errors x {lf['scale']:.3g}, x {lf['scale95']:.3g} for the 95 % interval): "
              f"{b['lens_flux_calibrated']:.1f} +- {b['lens_flux_err_total']:.1f} photons; 95 % interval "
              f"[{b['lens_flux_interval95'][0]:.1f}, {b['lens_flux_interval95'][1]:.1f}]")
    if registration is not None:
        print(f"registration: theta_E registered as given {registration['theta_e_registered']:.6f}; with the "
              f"offsets fitted {b['theta_e']:.6f} (curvature sigma {b['sigma_laplace']:.6f} given the offsets, "
              f"{registration['sigma_theta_e_marginal']:.6f} with them marginalised)")
    if check is not None:
        print(f"bias check: the noise-free best-fit model refits at theta_E = {check['theta_e_refit']:.6f} "
              f"({check['bias']:+.6f} arcsec)")


# --------------------------------------------------------------------------- mc
def campaign_checks(res, theta_true, lo, hi):
    """Bracket-edge fits and bias of a campaign (:mod:`nsmass.inference.rules`), as numbers
    and warnings."""
    from ..inference.rules import BIAS_SE_WARN, RULES, at_bracket_edge, bias_check

    best = np.asarray(res.best, float)
    at_edge = int(np.sum(at_bracket_edge(best, lo, hi)))
    n = best.size
    b = bias_check(best, theta_true)
    warns = []
    if at_edge:
        warns.append(f"{at_edge} of {n} fits sit at the edge of the bracket [{lo:.6g}, {hi:.6g}]\": the error is "
                     "truncated by the bracket; widen --bracket or collect more photons")
    if b["biased"]:
        warns.append(f"the fits are biased: mean theta_E - true = {b['bias']:+.3g}\" ({b['bias'] / theta_true:+.1%}, "
                     f"{abs(b['bias_se']):.1f} standard errors > {BIAS_SE_WARN:g}): the quoted scatter is not the "
                     "error on theta_E")
    return {"at_bracket_edge": at_edge, "bias": b["bias"],
            "bias_standard_errors": b["bias_se"] if np.isfinite(b["bias_se"]) else None, "rules": RULES}, warns


def _interrupt_message(done, n, checkpoint):
    if checkpoint:
        return (f"interrupted after {done} of {n} realisations; they are saved in {checkpoint}. "
                "Run the same command again to resume")
    return f"interrupted after {done} of {n} realisations (no --checkpoint, so nothing was saved)"


def run_with_interrupt(fn, n, checkpoint):
    from ..inference.montecarlo import checkpoint_count

    try:
        return fn()
    except KeyboardInterrupt:
        done = checkpoint_count(checkpoint) if checkpoint else 0
        raise Interrupted(_interrupt_message(done, n, checkpoint)) from None


def cmd_mc(a):
    from ..inference.montecarlo import CampaignSpec, run_campaign
    from ..model.shapelets import ShapeletBasis

    from ..forecast.run import check_scheduler

    check_output_file(a.checkpoint, "--checkpoint")
    check_scheduler(a.scheduler)
    cfg, fit_psf, sim_psf = telescope(a, sim_config(a))
    beta = a.beta if a.beta is not None else basis(a, cfg.grid).beta
    lo, hi = a.bracket if a.bracket else (0.5 * cfg.theta_e, 1.5 * cfg.theta_e)
    method = a.method
    spec = CampaignSpec(sim=cfg, basis=ShapeletBasis(beta, a.nmax, a.basis), bracket=(lo, hi),
                        variance=a.variance, method=method, seed=a.seed, prior_sigma=a.prior_sigma,
                        psf=fit_psf, sim_psf=sim_psf, lens_light=None if a.lens_light == "none" else a.lens_light)
    if a.scheduler:
        from ..forecast.run import dask_client

        with dask_client(a.scheduler) as client:
            res = run_with_interrupt(lambda: run_campaign(spec, a.realizations, checkpoint=a.checkpoint,
                                                          batch=a.batch, progress=not a.no_progress, client=client),
                                     a.realizations, a.checkpoint)
    else:
        res = run_with_interrupt(lambda: run_campaign(spec, a.realizations, checkpoint=a.checkpoint, batch=a.batch,
                                                      progress=not a.no_progress), a.realizations, a.checkpoint)
    s = res.summary()
    checks, warns = campaign_checks(res, cfg.theta_e, lo, hi)
    for w in warns:
        warn("mc", w)
    out = {**s, "best": res.best.tolist(), "theta_e_true": cfg.theta_e, "bracket": [lo, hi], **checks,
           "variance": a.variance, "seed": a.seed, "method": method, "lens_light": a.lens_light,
           "lens_flux_true": cfg.lens_flux,
           "psf": None if fit_psf is None else fit_psf.name, "warnings": warns}
    if a.json:
        print_json(out)
    else:
        print(f"theta_E = {s['median']:.6f} -{s['err_minus']:.6f} +{s['err_plus']:.6f} arcsec "
              f"(std {s['std']:.6f}, n = {s['n']}, true {cfg.theta_e}); {checks['at_bracket_edge']} fits at the "
              f"bracket edge; bias {checks['bias']:+.2e}\"")


# --------------------------------------------------------------------------- beta
def cmd_beta(a):
    from ..inference.beta import evidence_beta, refregier_beta
    from ..observation.io import read_fits

    data = read_fits(a.image)
    g = data.grid
    rule = refregier_beta(g.pixscale, max(g.field))
    psf = psf_from_args(a, data.pixscale, data.psf)
    out = {"refregier": rule, "refregier_1sig": refregier_beta(g.pixscale, max(g.field), sig=1),
           "psf": None if psf is None else psf.name, "warnings": []}
    if a.theta_e is not None:
        best, tried, bounds = evidence_beta(data, tuple(a.lens_pix), a.theta_e, n_max=a.nmax, kind=a.basis,
                                            prior_sigma=a.prior_sigma, progress=not a.no_progress,
                                            bounds=a.beta_range, return_bounds=True,
                                            instrument=psf)
        at_bound = bool(np.isclose(best, bounds[0], rtol=1e-2) or np.isclose(best, bounds[1], rtol=1e-2))
        out.update({"evidence": best, "tried": [[b, v] for b, v in tried], "bounds": list(bounds),
                    "at_bound": at_bound})
        if at_bound:
            out["warnings"].append(f"the evidence-maximising beta {best:.5g}\" is at the search bound "
                                   f"[{bounds[0]:.5g}, {bounds[1]:.5g}]\": the evidence keeps rising beyond it, "
                                   "so this is not a maximum (try another n_max, or check the image)")
    for w in out["warnings"]:
        warn("beta", w)
    if a.json:
        print_json(out)
    else:
        print(f"Refregier rule sqrt(pixel x field) = {rule:.5f} arcsec (1 significant figure: "
              f"{out['refregier_1sig']:g})")
        if "evidence" in out:
            print(f"evidence-maximising beta at theta_E = {a.theta_e} arcsec: {out['evidence']:.5f} arcsec"
                  + ("  [AT THE SEARCH BOUND]" if out["at_bound"] else ""))


# --------------------------------------------------------------------------- reproduce, demo
def cmd_reproduce(a):
    from ..studies.paper import run_readings, run_table1

    check_output_dir(a.out)
    if a.photons is not None and a.what != "realgal":
        raise InputError(f"--photons is realgal's (the galaxy's photons per image), not {a.what}'s")
    cases = [k - 1 for k in (a.cases or [1, 2, 3, 4])]
    if any(not 0 <= k < 4 for k in cases):
        raise InputError(f"--cases are Table 1 rows 1..4, got {a.cases}")
    if a.what == "telescope":
        from ..studies.telescope import CONFIGS, run_telescope

        configs = a.configs or list(CONFIGS)
        unknown = [c for c in configs if c not in CONFIGS]
        if unknown:
            raise InputError(f"unknown --configs {', '.join(unknown)}: choose from {', '.join(CONFIGS)}")
        run_telescope(a.out, n=a.realizations, seed=a.seed, quick=a.quick, cases=cases, configs=configs,
                      batch=a.batch, progress=not a.no_progress, method=a.method)
        print((Path(a.out) / "telescope.md").read_text())
        return
    if a.what == "epochs":
        from ..studies.epochs import CONFIGS, SOURCES, run_epochs

        configs = a.configs or list(CONFIGS)
        unknown = [c for c in configs if c not in CONFIGS]
        if unknown:
            raise InputError(f"unknown --configs {', '.join(unknown)}: choose from {', '.join(CONFIGS)}")
        sources = a.sources or list(SOURCES)
        bad = [s for s in sources if s not in SOURCES]
        if bad:
            raise InputError(f"unknown --sources {', '.join(bad)}: choose from {', '.join(SOURCES)}")
        shared = Path(__file__).resolve().parents[3].parent / "shared"
        run_epochs(a.out, n=a.realizations, seed=a.seed, quick=a.quick, sources=sources, configs=configs,
                   shared=a.shared or shared, batch=a.batch, progress=not a.no_progress)
        print((Path(a.out) / "epochs.md").read_text())
        return
    if a.what == "realgal":
        from ..studies.realgal import ALL_MODELS, MODELS, run_realgal

        models = a.models or list(MODELS)
        bad = [m for m in models if m not in ALL_MODELS]
        if bad:
            raise InputError(f"unknown --models {', '.join(bad)}: choose from {', '.join(ALL_MODELS)}")
        shared = Path(a.shared) if a.shared else Path(__file__).resolve().parents[3].parent / "shared"
        run_realgal(a.out, n=a.realizations, seed=a.seed, quick=a.quick,
                    galaxies=a.galaxies or shared / "data" / "galaxies", progress=not a.no_progress,
                    sources=tuple(a.sources or ("aegis",)), models=tuple(models),
                    **({} if a.photons is None else {"photons": a.photons}))
        print((Path(a.out) / "realgal.md").read_text())
        return
    if a.what == "readings":
        run_readings(a.out, n=a.realizations, seed=a.seed, progress=not a.no_progress)
        print((Path(a.out) / "readings.md").read_text())
        return
    run_table1(a.out, n=a.realizations, seed=a.seed, method=a.method, batch=a.batch, progress=not a.no_progress,
               quick=a.quick, cases=cases)
    print((Path(a.out) / "table1.md").read_text())


def cmd_demo(a):
    """Paper Fig. 1 case: simulate, fit, print theta_E with its error, write figures."""
    from ..studies.paper import figure_case

    out = check_output_dir(a.out)
    fit = figure_case(out, seed=a.seed)
    print(f"nsmass {__version__}: paper Fig. 1 case (theta_E = 0.005\", lens at (2.5, -2.5) pixels, seed {a.seed})")
    print(f"best-fit theta_E = {fit.theta_e:.5f} -{fit.err_minus:.5f} +{fit.err_plus:.5f} arcsec "
          f"(curvature sigma {fit.sigma_laplace:.5f})")
    print(f"residual chi2 = {fit.chi2:.1f}, -2lnL = {fit.neg2lnl:.1f}, dof = {fit.dof}, "
          f"reduced chi2 = {fit.reduced_chi2:.3f}")
    print(f"figures: {out / 'fig1_lensed_image.png'}, {out / 'fig2_chi2.png'}")


# --------------------------------------------------------------------------- parsers
def add_parsers(sub, fmt):
    s = sub.add_parser("simulate", help="simulate a lensed, noisy image (FITS: IMAGE, VARIANCE, PIXSCALE)",
                       formatter_class=fmt)
    add_sim_args(s)
    s.add_argument("--seed", type=seed_int, default=0, help="random seed, 0 to 2^32-1 (default: %(default)s)")
    s.add_argument("--variance", choices=("data", "model"), default="data",
                   help="VARIANCE = raw counts (data, the paper) or expected counts (model) (default: %(default)s)")
    add_psf_args(s, presets=True)
    s.add_argument("--lens-flux", type=nonneg_float, default=0.0,
                   help="photons from the lens itself: a point source at the lens, through the PSF "
                        "(default: %(default)s, a dark lens)")
    s.add_argument("--filter", default=None, help="band written as FILTER (e.g. J) (default: none)")
    s.add_argument("--lens-off-frame", action="store_true",
                   help="allow a lens outside the field (an epoch in which the pulsar has left it: an unlensed "
                        "image of the galaxy, to fit jointly with lensed ones) (default: refused)")
    s.add_argument("--radec", nargs=2, default=None, metavar=("RA", "DEC"),
                   help="write a celestial WCS (TAN, ICRS): the sky position of the central pixel, sexagesimal or "
                        "decimal degrees (default: no WCS)")
    s.add_argument("--pa-deg", type=finite_float, default=0.0,
                   help="with --radec: position angle of the +y axis east of north [deg] (default: %(default)s, "
                        "north up, east left)")
    s.add_argument("--date-obs", default=None,
                   help="observation date written as DATE-OBS/MJD-OBS (ISO, UTC, e.g. 2026-05-04T03:00:00) "
                        "(default: none)")
    s.add_argument("--out", required=True, help="output FITS path")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("scan", help="-2 ln L(theta_E) on a grid + best fit for one or several FITS frames of a galaxy",
                       formatter_class=fmt)
    s.add_argument("image", nargs="+",
                   help="FITS with IMAGE, VARIANCE (and optional MASK) extensions and PIXSCALE; several frames of "
                        "the same galaxy (epochs) are fitted together: one theta_E, shared shapelet coefficients, "
                        "each frame with its own lens position, PSF, variance and mask")
    add_lens_position_args(s)
    s.add_argument("--grid", type=positive_float, nargs=3, required=True, metavar=("LO", "HI", "N"),
                   help="theta_E grid: LO, HI [arcsec] and the number of points N (an integer >= 2)")
    add_basis_args(s, source=True)
    add_psf_args(s)
    s.add_argument("--lens-light", choices=("none", "point"), default="none",
                   help="the lens's own light in the model: none, or a point source at the lens (PSF-shaped), "
                        "its flux marginalised with the coefficients and reported in photons (default: %(default)s)")
    add_registration_arg(s, "fit")
    s.add_argument("--psf-sampling", choices=("coarsest", "given"), default="coarsest",
                   help="coarsest: an optical PSF sampled finer than 3 cells per pixel is resampled (flux-conserving) "
                        "to the coarsest pixscale/k, k >= 3, whose point-source image stays within 1 %% of its peak "
                        "and that keeps >= 2.5 cells per FWHM (stderr and the JSON's 'psf_sampling' say so); given: "
                        "fit at the PSF's own sampling (default: %(default)s)")
    s.add_argument("--bias-check", action="store_true",
                   help="refit a noise-free image of the best-fit model (same PSF, weights, mask): the shift is the "
                        "estimator's own bias at this configuration (the marginal likelihood's Occam term), "
                        "reported in 'bias_check' and warned about above 0.25 sigma (default: off; one more fit)")
    s.add_argument("--json", action="store_true", help="JSON on stdout (NaN written as null)")
    s.add_argument("--plot", default=None, help="write the chi^2 curve to this PNG (default: no plot)")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_scan)

    s = sub.add_parser("mc", help="Monte-Carlo theta_E error of a configuration", formatter_class=fmt)
    add_sim_args(s)
    add_basis_args(s)
    s.add_argument("--realizations", type=positive_int, default=300, help="noise realisations (default: %(default)s)")
    s.add_argument("--seed", type=seed_int, default=0, help="random seed, 0 to 2^32-1 (default: %(default)s)")
    s.add_argument("--variance", choices=("data", "model"), default="data",
                   help="sigma^2 = raw counts (data, the paper) or expected counts (model) (default: %(default)s)")
    s.add_argument("--bracket", type=positive_float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="theta_E search range [arcsec] (default: 0.5 and 1.5 x true)")
    s.add_argument("--checkpoint", default=None,
                   help="checkpoint .npz: resume a killed run without repeats (default: none)")
    canonical(s, "--chunk", 8, dest="batch", type=positive_int, help="realisations per compiled batch (default: 8)")
    alias(s, "--batch", "--chunk", new_dest="batch", type=positive_int)
    s.add_argument("--scheduler", default=None,
                   help="run the batches on this Dask scheduler (tcp://host:8786) as tasks; same numbers as "
                        "serially (default: in this process)")
    add_psf_args(s, presets=True)
    add_campaign_light_args(s)
    s.add_argument("--json", action="store_true", help="JSON on stdout")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_mc)

    s = sub.add_parser("beta", help="shapelet scale: Refregier rule and the evidence-maximising beta",
                       formatter_class=fmt)
    s.add_argument("image", help="FITS image in the nsmass layout")
    s.add_argument("--lens-pix", type=finite_float, nargs=2, default=(2.5, -2.5), metavar=("X", "Y"),
                   help="lens offset from the central pixel [pixels] " + PAPER)
    s.add_argument("--theta-e", type=positive_float, default=None,
                   help="theta_E [arcsec] at which to maximise the evidence (default: none, the rule only)")
    add_basis_args(s, method=False)
    s.add_argument("--beta-range", type=positive_float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="search range of the evidence maximum [arcsec] (default: one pixel to half the field)")
    add_psf_args(s)
    s.add_argument("--json", action="store_true", help="JSON on stdout")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_beta)

    s = sub.add_parser("reproduce", help="reproduce the paper's results", formatter_class=fmt)
    s.add_argument("what", choices=("table1", "readings", "telescope", "epochs", "realgal"),
                   help="table1: Table 1 + Fig. 1 + Fig. 2; readings: the Fig. 1 case's MC error and chi^2 under "
                        "the plausible readings of the paper's text; telescope: Table 1 through the 30-m PSFs "
                        "(J, J Strehl 0.4, K Strehl 0.7) and the bias of an ignored or mis-sized PSF; epochs: "
                        "one epoch vs two (mu = 50, 100 mas/yr) vs lensed + unlensed at equal exposure, through J "
                        "(docs/reproduction/epochs.md); realgal: theta_E of real HST galaxies rendered by lenstronomy, "
                        "by source model (--source auto vs the paper's shapelets), with coverage and misfit warnings "
                        "(docs/reproduction/realgal.md; --realizations images, default 300 -- try 24)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--realizations", type=positive_int, default=300, help="per case (default: %(default)s)")
    s.add_argument("--seed", type=seed_int, default=0, help="random seed (default: %(default)s)")
    s.add_argument("--method", choices=("fast", "direct"), default="fast",
                   help="likelihood path (default: %(default)s)")
    canonical(s, "--chunk", 8, dest="batch", type=positive_int, help="realisations per compiled batch (default: 8)")
    alias(s, "--batch", "--chunk", new_dest="batch", type=positive_int)
    s.add_argument("--quick", action="store_true",
                   help="table1/telescope on a 31x31 field with n_max = 8: checks the pipeline, not the paper's "
                        "numbers")
    s.add_argument("--cases", type=positive_int, nargs="+", default=None, metavar="K",
                   help="table1/telescope: Table 1 rows to run, 1..4 (default: all)")
    s.add_argument("--configs", nargs="+", default=None, metavar="NAME",
                   help="telescope: configurations, of none J J_S0.4 K_S0.7 J_ignored J_wide5 J_narrow5; "
                        "epochs: of one half mu50 mu100 unlensed (default: all)")
    s.add_argument("--sources", nargs="+", default=None, metavar="NAME",
                   help="epochs: paper (the cored de Vaucouleurs galaxy) and/or aegis (a real HST galaxy from "
                        "../shared/data/galaxies) (default: both); realgal: aegis (the HST stamps) and/or knots "
                        "(GalSim's clumpy RandomKnots galaxies) (default: aegis)")
    s.add_argument("--shared", default=None,
                   help="epochs, realgal: the shared data folder holding data/galaxies (default: ../shared of the "
                        "checkout)")
    s.add_argument("--galaxies", default=None,
                   help="realgal: the folder of the AEGIS stamps and catalogues (default: SHARED/data/galaxies)")
    s.add_argument("--models", nargs="+", default=None, metavar="NAME",
                   help="realgal: source models, of auto shapelets patch (default: auto shapelets)")
    s.add_argument("--photons", type=positive_float, default=None,
                   help="realgal: the lensed galaxy's photons per image (default: 2e6; the source systematic is "
                        "calibrated on runs at 5e5, 2e6 and 8e6 and checked at others)")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_reproduce)

    s = sub.add_parser("demo", help="simulate the paper's Fig. 1 case, fit it, print theta_E, write figures",
                       formatter_class=fmt)
    s.add_argument("--out", default="nsmass-out", help="output folder (default: %(default)s)")
    s.add_argument("--seed", type=seed_int, default=1, help="random seed (default: %(default)s)")
    s.set_defaults(func=cmd_demo)
