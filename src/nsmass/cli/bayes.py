"""``nsmass sample`` / ``nsmass summarize`` / ``nsmass compare``: the Bayesian commands
(NumPyro/ArviZ are imported only when these run)."""

import json
import sys

import numpy as np

from ..errors import InputError
from .options import (add_dm_model_arg, add_lens_position_args, add_psf_args, add_registration_arg,
                      add_sampler_args, basis, check_distinct_frames, check_output_dir, check_output_file, finite_float,
                      lens_moves_with_frame, lens_offset, nonneg_float, nonneg_int, positive_float, positive_int,
                      print_json, psf_from_args)
from .vocabulary import alias, canonical, lens_err_mas_or_pix, quantity

__all__ = ["add_parsers"]


def _distance_prior(a, lens=None):
    """``(DistancePrior, where it came from)``: the command line's --parallax-mas or
    --distance-pc, else the lens ephemeris's parallax or DM distance (``--pulsar``)."""
    if a.parallax_mas is None and a.distance_pc is None:
        dm_model = getattr(a, "dm_model", "auto")
        got = lens.distance_prior(dm_model) if hasattr(lens, "distance_prior") else None
        if got is None:
            raise InputError("a distance prior is needed: give --distance-pc (with --distance-err) or "
                             "--parallax-mas (with --parallax-err-mas)"
                             + (f"; {lens.no_distance_reason(dm_model)}" if hasattr(lens, "no_distance_reason")
                                else ""))
        return got
    prior = _distance_prior_from_flags(a)
    unit = "mas" if prior.kind == "parallax" else ("(fractional)" if prior.kind == "lognormal" else "pc")
    return prior, f"{prior.kind} {prior.value:g} +- {prior.error:g} {unit} (command line)"


def _q(value, unit):
    from astropy import units as u

    return float(value) * u.Unit(unit)


def _distance_err_pc(q, distance_pc):
    """``--distance-err`` in pc: a length as given, a fraction (10%) of the distance."""
    from astropy import units as u

    if q.unit.is_equivalent(u.pc):
        return float(q.to_value(u.pc))
    return float(q.to_value(u.dimensionless_unscaled)) * float(distance_pc)


def _lens_err_flags(a):
    """``--lens-err`` as the mas / pixel numbers the specs read."""
    a.lens_err_mas, pix = lens_err_mas_or_pix(a.lens_err)
    a.lens_err_arcsec, a.lens_err_pix = None, 0.0 if pix is None else pix


def _distance_prior_from_flags(a):
    from ..model.priors import DistancePrior

    if a.parallax_mas is not None:
        if a.parallax_err_mas is None:
            raise InputError("--parallax-mas needs --parallax-err-mas")
        return DistancePrior.parallax(a.parallax_mas, a.parallax_err_mas)
    if a.distance_err is None:
        raise InputError("--distance-pc needs --distance-err (e.g. 30pc or 10%)")
    a.distance_err_pc = _distance_err_pc(a.distance_err, a.distance_pc)
    if a.distance_kind == "lognormal":
        if not (a.distance_pc > 0):
            raise InputError(f"distance must be finite and > 0 pc, got {a.distance_pc!r}")
        return DistancePrior.lognormal(a.distance_pc, a.distance_err_pc / a.distance_pc)
    return DistancePrior.gaussian(a.distance_pc, a.distance_err_pc)


def _spec_from_args(a, data, lens_at, lens_err_mas=None, distance=None, shapelets=None, coef_sigma=None,
                    off_frame=False):
    """One frame's LensModelSpec from the flags (``shapelets``/``coef_sigma``: the shared
    ones of several frames; ``off_frame``: the lens lies off this frame)."""
    from ..model.bayes import LensModelSpec, default_coef_sigma
    from ..model.priors import LensPrior, SkyPrior, StrengthPrior

    grid = data.grid
    shapelets = basis(a, grid) if shapelets is None else shapelets
    if a.sky is not None:
        sky = float(a.sky)
    elif data.sky is not None:
        sky = data.sky
    elif a.model == "full" and a.likelihood == "poisson":
        raise InputError(
            "the Poisson likelihood needs the sky level that was subtracted from IMAGE: give --sky "
            "(counts per pixel; nsmass simulate writes it as SKYPIX), or use --likelihood gaussian / --model collapsed")
    else:
        sky = 0.0
    if a.sample_sky:
        err = a.sky_err if a.sky_err is not None else max(0.01 * sky, 1.0)
        sky = SkyPrior(sky, err)
    lx, ly = lens_at
    err_arcsec = a.lens_err_mas / 1000.0 if a.lens_err_mas is not None else a.lens_err_arcsec
    if lens_err_mas is not None:  # an ephemeris: its errors at this epoch (+) the frame tie (+) --lens-err-*
        err_arcsec = max(lens_err_mas) / 1000.0
    if err_arcsec is not None:
        lens = LensPrior.from_arcsec(lx, ly, err_arcsec, grid.pixscale)
    else:
        lens = LensPrior(lx, ly, a.lens_err_pix)
    if a.param == "theta_e":
        strength = StrengthPrior("theta_e", 0.0, a.theta_e_max)
    else:
        strength = StrengthPrior.mass(*a.mass_range)
    if coef_sigma is None:
        coef_sigma = a.coef_sigma if a.coef_sigma is not None else default_coef_sigma(data.clean_image, grid.pixscale)
    lens_light = None if a.lens_light == "none" or off_frame else a.lens_light
    # the lens's flux: a weakly informative Normal(0, total counts of the image) [photons]
    flux_sigma = float(np.sum(np.abs(data.clean_image))) if lens_light else None
    return LensModelSpec.from_exposure(data, shapelets, coef_sigma, lens, strength, distance, sky=sky,
                                       source_distance_pc=a.source_distance_pc, likelihood=a.likelihood,
                                       lens_light=lens_light, lens_flux_sigma=flux_sigma).replace(
        lens_off_frame=off_frame)


def _sampler_config(a):
    from ..inference.nuts import SamplerConfig

    return SamplerConfig(chains=a.chains, warmup=a.warmup, samples=a.samples, seed=a.seed,
                         target_accept=a.target_accept, max_tree_depth=a.max_tree_depth, mass_matrix=a.mass_matrix,
                         progress=not a.no_progress, chain_method=a.chain_method)


def _host_devices(a):
    """``--chain-method parallel``: one CPU device per chain (sharing the cores), made before
    JAX starts (a process that has already computed keeps its devices: the chains then run
    one after another, with a warning)."""
    if a.chain_method == "parallel":
        from ..inference.nuts import set_host_devices

        set_host_devices(a.chains)


def _save_and_report(idata, out):
    """Write the posterior atomically, then print its summary table and warnings."""
    from ..inference.diagnostics import PPC_P_MIN, format_table, ppc_pvalue, summarize
    from ..inference.posterior import save_netcdf

    p = ppc_pvalue(idata)
    if p is not None:
        for name in idata.groups():
            idata[name].attrs["nsmass_ppc_pvalue"] = json.dumps(p)
    save_netcdf(idata, out)
    rows, warns = summarize(idata)
    print(format_table(rows))
    if p is not None:
        n = idata.posterior_predictive.sizes["chain"] * idata.posterior_predictive.sizes["draw"]
        print(f"posterior-predictive p-value (chi^2 discrepancy, {n} draws): {p:.3f}")
        if p < PPC_P_MIN:
            warns.append(f"the posterior-predictive p-value is {p:.3g} (rule: < {PPC_P_MIN:g}, a 3-sigma tail): "
                         "replicated images fit the model better than the observed one -- the model does not hold "
                         "the data (source model, PSF, variance)")
    for w in warns:
        print(f"WARNING: {w}")


def _lens_err(a, geo):
    """An ephemeris's position error at the frame's epoch [mas], the user's --lens-err-* added
    in quadrature (the WCS's own registration error); None without an ephemeris."""
    if geo.lens_err_mas is None:
        return None
    extra = a.lens_err_mas if a.lens_err_mas is not None else (
        1e3 * a.lens_err_arcsec if a.lens_err_arcsec is not None else 0.0)
    return tuple(float(np.hypot(e, extra)) for e in geo.lens_err_mas)


def _frame_attrs(a, data, lens_radec):
    """NetCDF attributes of the frame: its file, and where known the lens prior's sky
    position [deg, ICRS] and the observation epoch [UTC]."""
    attrs = {"nsmass_image": str(a.image[0])}
    if lens_radec is not None:
        attrs["nsmass_lens_radec_deg"] = f"{lens_radec[0]:.10f} {lens_radec[1]:.10f}"
    if data.epoch is not None:
        attrs["nsmass_epoch_utc"] = data.epoch.utc.isot
    return attrs


def cmd_sample(a):
    from ..inference.nuts import sample_posterior
    from ..inference.posterior import to_inference_data
    from ..observation.io import read_fits

    check_output_file(a.out, inputs=[("image", p) for p in a.image] + [("--psf", getattr(a, "psf", None))])
    check_output_dir(a.plots, "--plots")
    _lens_err_flags(a)
    _host_devices(a)
    check_distinct_frames(a.image)
    if len(a.image) > 1:
        return _sample_frames(a)
    if a.registration_err_mas:
        raise InputError("--registration-err-mas needs several frames (frame 1 is the reference)")
    data = read_fits(a.image[0])
    data = data.with_psf(psf_from_args(a, data.pixscale, data.psf))  # --psf / presets, else the file's
    lens_at, lens_radec, geo, lens = lens_offset(a, data, a.image[0])
    distance, distance_from = _distance_prior(a, lens)
    print(f"distance prior: {distance_from}", file=sys.stderr)
    source = _sample_source(a, data, lens_at)
    spec = _spec_from_args(a, data, lens_at, _lens_err(a, geo), distance,
                           **({} if source is None else {"shapelets": source.basis, "coef_sigma": source.prior_sigma}))
    hyper = _source_hyperparameters(a, source)
    if hyper is not None:
        spec = spec.replace(coef_hyperprior=hyper)
    counts = data.raw_counts(float(spec.sky) if spec.sky_known else float(spec.sky.mean))
    cfg = _sampler_config(a)
    print(f"nsmass sample: {a.model} model, {spec.basis.size} {spec.basis.kind} shapelets (beta={spec.basis.beta:g}\", "
          f"n_max={spec.basis.n_max}), {cfg.chains} chains x ({cfg.warmup} warmup + {cfg.samples} draws)",
          file=sys.stderr)
    res = sample_posterior(spec, counts, model=a.model, config=cfg,
                           variance=data.variance if a.model == "collapsed" else None)
    attrs = _frame_attrs(a, data, lens_radec)
    attrs["nsmass_distance_prior"] = distance_from
    attrs["nsmass_source"] = json.dumps({"source": "shapelets"} if source is None else source.to_dict() | {
        "hyperparameters": ({"treatment": "profiled at the evidence's maximum (collapsed model)"} if hyper is None
                            else {"treatment": "sampled (full model)"} | hyper.to_dict())})
    if source is not None:
        from ..inference.systematics import load_systematic

        sy = load_systematic("auto")
        if sy is not None:  # the image's S/N against the calibration's (summarize repeats the warning)
            sy = sy.for_frames([data])
            if sy["snr_problem"]:
                print(f"nsmass sample: WARNING: source systematic: {sy['snr_problem']}", file=sys.stderr)
        attrs["nsmass_source_systematic"] = json.dumps(sy)
    if hasattr(lens, "to_attrs"):
        attrs["nsmass_lens_ephemeris"] = json.dumps(lens.to_attrs())
    idata = to_inference_data(res, ppc_draws=a.ppc_draws, seed=a.seed + 1, extra_attrs=attrs)
    _save_and_report(idata, a.out)
    print(f"posterior: {a.out}")
    if a.plots:
        from ..plots.posterior import posterior_figures

        paths = posterior_figures(idata, a.plots)
        print("plots: " + ", ".join(paths.values()))


def _sample_source(a, data, lens_at):
    """``--source auto``: the evidence's basis and order-law prior
    (:func:`~nsmass.inference.source.choose_source`) at its best theta_E in
    ``(theta_max / 50, theta_max)`` (``theta_max`` = --theta-e-max, 0.05" with --param mass),
    printed on stderr; None for ``--source shapelets``."""
    if a.source == "shapelets":
        return None
    if a.coef_sigma is not None:
        raise InputError("--coef-sigma sets one width for every coefficient by hand, while --source auto chooses "
                         "the prior by the evidence: give --source shapelets with --coef-sigma, or drop it")
    from ..inference.source import choose_source

    hi = a.theta_e_max if a.param == "theta_e" else 0.05
    lens_light = None if a.lens_light == "none" else a.lens_light
    ch = choose_source(data, lens_at, hi / 4, lens_light=lens_light, n_max=a.nmax, beta=a.beta,
                       kind=a.basis or "triangular", theta_range=(hi / 50, hi), progress=not a.no_progress)
    print(f"nsmass sample: source: {ch.summary()}", file=sys.stderr)
    return ch


def _source_hyperparameters(a, source):
    """``--source auto`` with the full model: the order law's hyperparameters sampled, ``ln
    amplitude`` uniform within :data:`~nsmass.model.source_prior.HYPER_E_FOLDS` of the
    evidence's and ``decay`` over the evidence search's range (an
    :class:`~nsmass.model.source_prior.OrderHyperprior`, said on stderr); None otherwise
    (the collapsed model profiles them: its coefficients are integrated out at the
    evidence's widths)."""
    if source is None or a.model != "full":
        return None
    from ..model.source_prior import OrderHyperprior

    h = OrderHyperprior.around(source.prior)
    (alo, ahi), (dlo, dhi) = h.amplitude_bounds, h.decay_bounds
    print(f"nsmass sample: the source prior's hyperparameters are sampled: ln amplitude ~ U(ln {alo:.3g}, ln {ahi:.3g}) "
          f"[count arcsec], decay ~ U({dlo:g}, {dhi:g}) (sites source_log_amplitude, source_decay)", file=sys.stderr)
    return h


def _frames_prior(a, frames, lens, extra_mas):
    """The frames' joint prior: with a pulsar ephemeris the lens positions tied by its
    timing errors (:func:`nsmass.observation.epochs.lens_covariance`; ``extra_mas``, each frame's own
    WCS error, independent); the registration offsets of ``--registration-err-mas``."""
    from ..observation.ephemeris import LensEphemeris
    from ..observation.epochs import lens_covariance
    from ..model.frames import FramesPrior

    cov = None
    if isinstance(lens, LensEphemeris):
        cov = lens_covariance(frames, lens, frame_tie_mas=a.frame_tie_mas, frame_err_mas=extra_mas)
        F = len(frames)
        corr = cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1]) if cov[0, 0] * cov[1, 1] > 0 else 0.0
        print(f"lens prior: {lens.label}'s positions in the {F} frames tied by its timing errors (correlation of "
              f"x in frames 1 and 2: {corr:.2f})", file=sys.stderr)
    reg = a.registration_err_mas
    reg_pix = tuple(reg / (1e3 * f.pixscale) for f in frames[1:])
    moves = lens_moves_with_frame(lens)
    if reg:
        print(f"registration: frames 2..{len(frames)} offset from frame 1 with prior sd {reg:g} mas per axis"
              + (" (the lens, placed from the sky, moves with its frame)" if moves else ""), file=sys.stderr)
    return FramesPrior(lens_cov=cov, registration_sigma_pix=reg_pix if reg else 0.0, registration_moves_lens=moves)


def _sample_frames(a):
    """``sample A.fits B.fits ...``: one theta_E and galaxy, a lens position per frame."""
    from ..inference.frames_nuts import frames_inference_data, sample_frames
    from ..observation.io import read_fits
    from ..model.bayes import default_coef_sigma
    from .fitting import _frame_psfs
    from .options import lens_geometry

    if a.sample_sky:
        raise InputError("--sample-sky is not supported with several frames: each frame's sky must be known")
    if a.source != "shapelets":
        raise InputError(f"--source {a.source} chooses the source on one frame: give --source shapelets (with --nmax, "
                         "--beta) to sample several frames")
    names = [str(p) for p in a.image]
    frames = _frame_psfs(a, [read_fits(p) for p in a.image], names)
    extra = a.lens_err_mas if a.lens_err_mas is not None else (
        1e3 * a.lens_err_arcsec if a.lens_err_arcsec is not None else 0.0)
    geo, lens = lens_geometry(a, frames, names, extra_err_mas=0.0)
    distance, distance_from = _distance_prior(a, lens)
    print(f"distance prior: {distance_from}", file=sys.stderr)
    b0 = basis(a, frames[0].grid)
    sigma = a.coef_sigma if a.coef_sigma is not None else default_coef_sigma(frames[0].clean_image,
                                                                            frames[0].pixscale)
    from dataclasses import replace

    specs = []
    for f, g in zip(frames, geo):
        b = replace(b0, cx=b0.cx + g.source_offset[0], cy=b0.cy + g.source_offset[1])
        err = None if g.lens_err_mas is None else tuple(float(np.hypot(e, extra)) for e in g.lens_err_mas)
        specs.append(_spec_from_args(a, f, g.lens_pix, err, distance, shapelets=b, coef_sigma=sigma,
                                     off_frame=not g.on_frame))
    counts = [f.raw_counts(float(s.sky)) for f, s in zip(frames, specs)]
    prior = _frames_prior(a, frames, lens, extra)
    cfg = _sampler_config(a)
    print(f"nsmass sample: {a.model} model over {len(frames)} frames, {b0.size} {b0.kind} shapelets "
          f"(beta={b0.beta:g}\", n_max={b0.n_max}), {cfg.chains} chains x ({cfg.warmup} warmup + {cfg.samples} draws)",
          file=sys.stderr)
    res = sample_frames(specs, counts, model=a.model, config=cfg, prior=prior,
                        variances=[f.variance for f in frames] if a.model == "collapsed" else None)
    attrs = {"nsmass_images": json.dumps(names), "nsmass_distance_prior": distance_from,
             "nsmass_frames_geometry": json.dumps([g.to_dict() for g in geo])}
    if hasattr(lens, "to_attrs"):
        attrs["nsmass_lens_ephemeris"] = json.dumps(lens.to_attrs())
    idata = frames_inference_data(res, extra_attrs=attrs, ppc_draws=a.ppc_draws, seed=a.seed + 1)
    _save_and_report(idata, a.out)
    print(f"posterior: {a.out} ({len(frames)} frames)")


def cmd_summarize(a):
    from ..inference.diagnostics import format_table, summarize
    from ..inference.posterior import load_netcdf

    check_output_dir(a.plots, "--plots")
    idata = load_netcdf(a.posterior)
    rows, warns = summarize(idata)
    attrs = idata.posterior.attrs
    systematic = _with_source_systematic(idata)
    if systematic is not None and systematic.get("snr_problem"):
        warns = warns + [f"source systematic: {systematic['snr_problem']}"]
    if a.json:
        out = {"variables": rows, "warnings": warns, "model": attrs.get("nsmass_model"),
               "with_source_systematic": systematic,
               "grad_evals_warmup": json.loads(attrs.get("nsmass_grad_evals_warmup", "null")),
               "grad_evals_sampling": json.loads(attrs.get("nsmass_grad_evals_sampling", "null")),
               "wall_s": json.loads(attrs.get("nsmass_wall_s", "null")),
               "chains": int(idata.posterior.sizes["chain"]), "draws": int(idata.posterior.sizes["draw"])}
        print_json(out)
    else:
        print(format_table(rows))
        if systematic is not None:
            from ..inference.systematics import from_dict

            for name, q in systematic["intervals"].items():
                lf = systematic.get("lens_flux")
                rule = (f"centred on the flux {lf['shift']:+.3g} sigma; errors x {lf['scale']:.3g}, x "
                        f"{lf['scale95']:.3g} for the 95 % interval" if name == "lens_flux"
                        else from_dict("auto", systematic).describe() if "seeds" in systematic
                        else f"errors x {systematic['scale']:.3g}" if "scale" in systematic
                        else f"{100 * systematic['fraction']:.2g} % of theta_E")
                print(f"{name} with the source model's systematic ({rule}, "
                      f"calibrated on {systematic['n_images']} real galaxies): median {q['median']:.6g}, 68 % "
                      f"[{q['p16']:.6g}, {q['p84']:.6g}], 95 % [{q['p2.5']:.6g}, {q['p97.5']:.6g}]")
        for w in warns:
            print(f"WARNING: {w}")
    if a.plots:
        from ..plots.posterior import posterior_figures

        paths = posterior_figures(idata, a.plots)
        print("plots: " + ", ".join(paths.values()), file=sys.stderr if a.json else sys.stdout)


def _with_source_systematic(idata, seed=0):
    """theta_E's and the mass's intervals with the calibrated source systematic folded in
    (``nsmass_source_systematic``, stored by ``sample --source auto``): theta_E's draws
    stretched about their median by sigma_total / sigma and moved to the calibrated centre (the
    median + ``shift`` sigma), with ``sigma_total = hypot(scale sigma, floor theta_E)``
    (``scale95``, ``floor95`` for the 95 % interval; sigma the draws' 16-84 % half-width, theta_E
    the centre; files without a floor or a shift: 0), the mass's with them (``M ~ theta_E^2``: each draw times its theta_E's ratio
    squared, so the distance's share is kept), and the lens flux's (its ``lens_flux`` factors:
    the draws' median + ``shift`` sigma, their spread about the median times ``scale``,
    ``scale95``); None without one.  Files written before the
    factors (a ``fraction`` floor, ``theta_E (1 + f z)``, ``z ~ N(0, 1)``) are read as written."""
    raw = idata.posterior.attrs.get("nsmass_source_systematic")
    sy = json.loads(raw) if raw else None
    if not sy:
        return None
    post = idata.posterior
    t = np.asarray(post["theta_e"])
    if "scale" in sy:  # sigma_total = hypot(s sigma, f theta_E), sigma the draws' 16-84 % half-width
        med = np.median(t)
        sig = 0.5 * float(np.subtract(*np.percentile(t, [84, 16])))
        c = med + sy.get("shift", 0.0) * sig  # the calibrated centre (files without a shift: the median)
        ratios = [(c + np.hypot(s * sig, f * c) / sig * (t - med)) / t
                  for s, f in ((sy["scale"], sy.get("floor", 0.0)), (sy["scale95"], sy.get("floor95", 0.0)))]
    else:  # the floor of earlier files
        g = np.random.default_rng(seed).standard_normal(t.shape)
        ratios = [1.0 + f * g for f in (sy["fraction"], sy["fraction95"])]
    out = {}
    for name, power in (("theta_e", 1), ("mass", 2)):
        if name not in post:
            continue
        # the 68 % interval (and the median) with the first, the 95 % one with the second
        out[name] = _quantiles(*((np.asarray(post[name]) * r**power).ravel() for r in ratios))
    lf = sy.get("lens_flux")
    if lf and "lens_flux" in post:  # the lens flux's: a shift and a scale about its draws' median
        x = np.asarray(post["lens_flux"]).ravel()
        med = np.median(x)
        sig = 0.5 * float(np.subtract(*np.percentile(x, [84, 16])))
        c = med + lf["shift"] * sig
        out["lens_flux"] = _quantiles(c + lf["scale"] * (x - med), c + lf["scale95"] * (x - med))
    return {**sy, "intervals": out}


def _quantiles(v68, v95):
    """The median and 68 % interval of the draws ``v68``, the 95 % interval of ``v95``."""
    p16, p50, p84 = np.percentile(v68, [16, 50, 84])
    p2, p97 = np.percentile(v95, [2.5, 97.5])
    return {"median": float(p50), "p16": float(p16), "p84": float(p84), "p2.5": float(p2), "p97.5": float(p97)}


def cmd_compare(a):
    from pathlib import Path

    _host_devices(a)

    from ..inference.comparison import (DISTANCE_SCENARIOS, TABLE1_CASES, compare_case, comparison_markdown,
                                        mass_budget, plot_comparison)
    from ..inference.nuts import SamplerConfig
    from ..observation.io import atomic_write_text, write_json
    from ..model.pixels import PixelGrid
    from ..model.shapelets import ShapeletBasis

    if a.only_mass and a.no_mass:
        raise InputError("--only-mass and --no-mass exclude each other (there would be nothing to compare): give one")
    out = Path(check_output_dir(a.out))
    out.mkdir(parents=True, exist_ok=True)
    if a.only_mass:
        cases = []
    elif a.theta_e is not None:
        cases = [{"theta_e": a.theta_e, "lens_pix": tuple(a.lens_pix)}]
    else:
        cases = TABLE1_CASES
    grid = PixelGrid(a.npix, a.npix, a.pixscale)
    basis = ShapeletBasis(a.beta, a.nmax)
    sampler = SamplerConfig(chains=a.chains, warmup=a.warmup, samples=a.samples, seed=a.seed,
                            progress=not a.no_progress, chain_method=a.chain_method)
    results, budgets = [], []
    for c in cases:
        print(f"case theta_E={c['theta_e']}\", lens {c['lens_pix']} ...", file=sys.stderr)
        results.append(compare_case(c["theta_e"], c["lens_pix"], grid=grid, basis=basis, photons=a.photons,
                                    seed=a.seed + 1, mc_realizations=a.realizations, sampler=sampler, full=not a.no_full,
                                    progress=not a.no_progress))
        write_json(out / "comparison.json", ({"cases": results, "mass": budgets}))
    if not a.no_mass:
        for sc in DISTANCE_SCENARIOS:
            print(f"mass budget {sc['name']} ...", file=sys.stderr)
            budgets.append(mass_budget(sc, grid=grid, basis=basis, photons=a.photons, seed=a.seed + 1,
                                       sampler=sampler, progress=not a.no_progress))
            write_json(out / "comparison.json", ({"cases": results, "mass": budgets}))
    md = comparison_markdown(results, budgets)
    atomic_write_text(out / "comparison.md", md + "\n")
    if results:
        plot_comparison(results, out / "comparison.png")
    print(md)
    print(f"wrote {out / 'comparison.json'}, {out / 'comparison.md'}, {out / 'comparison.png'}")


def add_parsers(sub, fmt):
    s = sub.add_parser("sample", help="NUTS posterior of theta_E, mass, distance and lens position (NetCDF)",
                       formatter_class=fmt)
    s.add_argument("image", nargs="+",
                   help="FITS with IMAGE, VARIANCE (optional MASK) and PIXSCALE; several frames of one galaxy are "
                        "sampled together (shared coefficients and theta_E, one lens position per frame)")
    add_lens_position_args(s, "lens prior centre, offset from the central pixel [pixels]", parallax=False)
    s.add_argument("--lens-err", type=quantity(("mas", "pix"), "2mas, 0.5pix"), default=None, metavar="Q",
                   help="astrometric 1-sigma of the lens position per axis, with its unit (2mas, 0.002arcsec, 0.5pix); "
                        "with a catalogue or timing position, added in quadrature to its own error (default: 0, fixed)")
    for unit in ("pix", "arcsec", "mas"):
        alias(s, f"--lens-err-{unit}", "--lens-err", convert=lambda v, a, unit=unit: _q(v, unit), type=nonneg_float)
    add_registration_arg(s, "sample")
    g = s.add_mutually_exclusive_group(required=False)
    g.add_argument("--distance-pc", type=finite_float, help="lens distance [pc] (with --distance-err)")
    g.add_argument("--parallax-mas", type=finite_float, help="lens parallax [mas] (with --parallax-err-mas)")
    s.add_argument("--distance-err", type=quantity(("pc", "%"), "30pc, 10%"), default=None, metavar="Q",
                   help="1-sigma error of --distance-pc, with its unit: a length (30pc, 0.03kpc) or a fraction of "
                        "the distance (10%%) (required with --distance-pc)")
    alias(s, "--distance-err-pc", "--distance-err", convert=lambda v, a: _q(v, "pc"), type=finite_float)
    s.add_argument("--distance-kind", choices=("gaussian", "lognormal"), default="gaussian",
                   help="gaussian in D, or lognormal (a DM distance; fractional error = err/D) (default: %(default)s)")
    s.add_argument("--parallax-err-mas", type=finite_float, default=None,
                   help="1-sigma parallax error [mas] (required with --parallax-mas)")
    add_dm_model_arg(s, "with --pulsar/--par and no parallax")
    s.add_argument("--source-distance-pc", type=finite_float, default=None,
                   help="finite source distance [pc] (default: infinity)")
    s.add_argument("--model", choices=("full", "collapsed"), default="full",
                   help="full: coefficients sampled (Poisson counts); collapsed: coefficients marginalised "
                        "analytically (Gaussian, VARIANCE) (default: %(default)s)")
    s.add_argument("--param", choices=("theta_e", "mass"), default="theta_e",
                   help="sample theta_E (uniform prior) or mass (log-uniform prior) (default: %(default)s)")
    s.add_argument("--theta-e-max", type=positive_float, default=0.02,
                   help="upper end of the uniform theta_E prior [arcsec] (default: %(default)s)")
    s.add_argument("--mass-range", type=positive_float, nargs=2, default=(0.01, 10.0), metavar=("LO", "HI"),
                   help="log-uniform mass prior with --param mass [Msun] (default: 0.01 10)")
    s.add_argument("--likelihood", choices=("poisson", "gaussian"), default="poisson",
                   help="full model's likelihood on the raw counts (default: %(default)s)")
    s.add_argument("--sky", type=nonneg_float, default=None,
                   help="sky subtracted from IMAGE [counts/pixel] (default: the SKYPIX header keyword)")
    s.add_argument("--sample-sky", action="store_true", help="sample the sky with a Gaussian prior around --sky")
    s.add_argument("--sky-err", type=positive_float, default=None,
                   help="sky prior sd [counts/pixel] (default: 1%% of the sky)")
    s.add_argument("--source", choices=("shapelets", "auto"), default="shapelets",
                   help="shapelets: --nmax/--beta/--basis with one --coef-sigma for every coefficient; auto: the "
                        "basis and order-law prior sigma_n = A (1+n)^-decay that maximise the evidence (as scan's "
                        "default, at the best theta_E of the prior's range); the full model then samples its amplitude and decay "
                        "(source_log_amplitude, source_decay), the collapsed one holds them at the evidence's choice; "
                        "stored in the NetCDF's nsmass_source; one frame (default: %(default)s)")
    s.add_argument("--coef-sigma", type=positive_float, default=None,
                   help="coefficient prior sd [count arcsec] (default: the image's L2 norm x pixel scale)")
    s.add_argument("--beta", type=positive_float, default=None,
                   help="shapelet scale [arcsec] (default: sqrt(pixel*field) to 1 significant figure, 0.03 for the "
                        "paper; with --source auto chosen by the evidence, held at this value if given)")
    s.add_argument("--nmax", type=nonneg_int, default=None,
                   help="maximum shapelet order (default: 21 per axis with --source shapelets; with --source auto "
                        "chosen by the evidence, held at this value if given)")
    s.add_argument("--basis", choices=("square", "triangular"), default=None,
                   help="shapelet index set (default: square with --source shapelets, triangular with --source auto)")
    add_psf_args(s)
    s.add_argument("--lens-light", choices=("none", "point"), default="none",
                   help="the lens's own light: a sampled lens_flux [photons] times the PSF at the lens, prior "
                        "Normal(0, total counts) (full model) (default: %(default)s)")
    add_sampler_args(s)
    s.add_argument("--target-accept", type=finite_float, default=0.8,
                   help="NUTS target acceptance probability, in (0, 1) (default: %(default)s)")
    s.add_argument("--max-tree-depth", type=positive_int, default=10,
                   help="NUTS maximum tree depth (2^depth - 1 leapfrog steps) (default: %(default)s)")
    s.add_argument("--mass-matrix", choices=("laplace", "diagonal", "dense"), default="laplace",
                   help="laplace: fixed dense matrix from the Hessian at the MAP; diagonal/dense: adapted in warmup "
                        "(default: %(default)s)")
    s.add_argument("--ppc-draws", type=nonneg_int, default=200,
                   help="posterior-predictive images to store (default: %(default)s)")
    s.add_argument("--plots", default=None, help="also write the summary plots to this folder (default: none)")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.add_argument("--out", required=True, help="output NetCDF (ArviZ InferenceData)")
    s.set_defaults(func=cmd_sample)

    s = sub.add_parser("compare", help="theta_E error: curvature vs MC vs collapsed NUTS vs full NUTS; mass budget",
                       formatter_class=fmt)
    s.add_argument("--out", required=True, help="output folder (comparison.json/.md/.png)")
    s.add_argument("--theta-e", type=positive_float, default=None,
                   help="one case instead of the four Table 1 cases [arcsec] (default: the four cases)")
    s.add_argument("--lens-pix", type=finite_float, nargs=2, default=(2.5, -2.5), metavar=("X", "Y"),
                   help="lens offset with --theta-e [pixels] (default: 2.5 -2.5)")
    s.add_argument("--npix", type=positive_int, default=71, help="grid side [pixels] (default: %(default)s)")
    s.add_argument("--pixscale", type=positive_float, default=0.004, help="pixel size [arcsec] (default: %(default)s)")
    s.add_argument("--beta", type=positive_float, default=0.03, help="shapelet scale [arcsec] (default: %(default)s)")
    s.add_argument("--nmax", type=nonneg_int, default=21, help="maximum shapelet order per axis (default: %(default)s)")
    s.add_argument("--photons", type=positive_float, default=3.5e6,
                   help="galaxy photons in the field [count] (default: %(default)s)")
    canonical(s, "--realizations", 100, type=nonneg_int, help="MC realisations per case (0: skip) (default: 100)")
    alias(s, "--mc", "--realizations", type=nonneg_int)
    add_sampler_args(s, seed_help="random seed")
    s.add_argument("--no-full", action="store_true", help="skip full NUTS")
    s.add_argument("--no-mass", action="store_true", help="skip the mass budget with distance priors")
    s.add_argument("--only-mass", action="store_true", help="only the mass budget (no theta_E cases)")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_compare)

    s = sub.add_parser("summarize", help="ArviZ summary table (and plots) of a posterior NetCDF", formatter_class=fmt)
    s.add_argument("posterior", help="NetCDF written by nsmass sample")
    s.add_argument("--plots", default=None,
                   help="write trace, posterior, pair, energy and residual PNGs here (default: no plots)")
    s.add_argument("--json", action="store_true", help="JSON on stdout")
    s.set_defaults(func=cmd_summarize)
