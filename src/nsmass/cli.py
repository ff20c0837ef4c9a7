"""``nsmass`` command line.  Units: arcsec for angles, pixels for positions (offsets
from the central pixel: x along FITS axis 1, y along axis 2), photon counts for images.

Every command sets JAX to float64 before any computation.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from . import __version__, enable_x64
from .errors import NsmassError

PAPER = "(Tian & Mao 2012 default: %(default)s)"


def _add_sim_args(p, theta_required=True):
    p.add_argument("--theta-e", type=float, required=theta_required, default=None if theta_required else 0.005,
                   help="true Einstein radius [arcsec]")
    p.add_argument("--lens-pix", type=float, nargs=2, default=(2.5, -2.5), metavar=("X", "Y"),
                   help="lens offset from the central pixel [pixels] " + PAPER)
    p.add_argument("--photons", type=float, default=3.5e6, help="galaxy photons in the field " + PAPER)
    p.add_argument("--sky-ratio", type=float, default=12.5, help="sky / galaxy photons in the field " + PAPER)
    p.add_argument("--npix", type=int, default=71, help="grid side [pixels] " + PAPER)
    p.add_argument("--pixscale", type=float, default=0.004, help="pixel size [arcsec] " + PAPER)
    p.add_argument("--r-e", type=float, default=1.0, help="de Vaucouleurs effective radius [arcsec] " + PAPER)
    p.add_argument("--r-c", type=float, default=None,
                   help="core radius [arcsec] (default: 2 pixels = 0.008 arcsec, the paper's)")
    p.add_argument("--supersample", type=int, default=1, help="sub-pixels per axis when simulating (default 1)")
    p.add_argument("--profile", choices=("devauc_core", "sersic"), default="devauc_core",
                   help="source: the paper's cored de Vaucouleurs (eq. 10) or a general Sersic (default: %(default)s)")
    p.add_argument("--sersic-n", type=float, default=4.0, help="Sersic index with --profile sersic")
    p.add_argument("--axis-ratio", type=float, default=1.0, help="Sersic axis ratio q (0 < q <= 1)")


def _sim_config(a):
    from .model.grid import PixelGrid
    from .model.simulate import SimulationConfig, SourceProfile

    grid = PixelGrid(a.npix, a.npix, a.pixscale)
    r_c = 2 * a.pixscale if a.r_c is None else a.r_c
    return SimulationConfig(theta_e=a.theta_e, lens_pix=tuple(a.lens_pix), grid=grid,
                            source=SourceProfile(a.profile, r_e=a.r_e, r_c=r_c, n=a.sersic_n, q=a.axis_ratio),
                            photons=a.photons,
                            sky_ratio=a.sky_ratio, supersample=a.supersample)


def _add_basis_args(p):
    p.add_argument("--beta", type=float, default=None,
                   help="shapelet scale [arcsec] (default: Refregier rule sqrt(pixel*field) rounded to 1 "
                        "significant figure, 0.03 for the paper set-up)")
    p.add_argument("--nmax", type=int, default=21, help="maximum shapelet order per axis " + PAPER)
    p.add_argument("--basis", choices=("square", "triangular"), default="square",
                   help="square: n1,n2 <= nmax (paper); triangular: n1+n2 <= nmax (default: %(default)s)")
    p.add_argument("--method", choices=("fast", "direct"), default="fast",
                   help="likelihood path: far-field expansion (fast) or dense design matrix (default: %(default)s)")
    p.add_argument("--prior-sigma", type=float, default=None,
                   help="Gaussian prior sigma on every shapelet coefficient [counts arcsec] (default: flat)")


def _basis(a, grid):
    from .inference.beta import refregier_beta
    from .model.shapelets import ShapeletBasis

    beta = a.beta if a.beta is not None else refregier_beta(grid.pixscale, max(grid.field), sig=1)
    return ShapeletBasis(beta, a.nmax, a.basis)


def _print_json(obj):
    json.dump(obj, sys.stdout, indent=2)
    sys.stdout.write("\n")


# --------------------------------------------------------------------------- commands
def cmd_simulate(a):
    from .io import write_fits
    from .model.simulate import simulate

    cfg = _sim_config(a)
    obs = simulate(cfg, a.seed, variance=a.variance)
    truth = {"TRUE_TE": cfg.theta_e, "LENS_X": cfg.lens_pix[0], "LENS_Y": cfg.lens_pix[1], "PHOTONS": cfg.photons,
             "SKYRATIO": cfg.sky_ratio, "SKYPIX": float(cfg.sky_per_pixel), "R_E": cfg.source.r_e,
             "R_C": cfg.source.r_c, "SOURCE": cfg.source.kind, "SUPERSMP": cfg.supersample,
             "VARMODEL": a.variance, "SEED": a.seed}
    write_fits(a.out, obs["image"], obs["variance"], cfg.grid.pixscale, truth=truth)
    print(f"wrote {a.out}: {cfg.grid.nx}x{cfg.grid.ny} pixels of {cfg.grid.pixscale}\", theta_E={cfg.theta_e}\", "
          f"lens at ({cfg.lens_pix[0]:g}, {cfg.lens_pix[1]:g}) pix, {cfg.photons:.3g} galaxy photons, "
          f"sky {cfg.sky_per_pixel:.1f}/pixel", file=sys.stderr)


def _likelihood(a, data):
    from .inference.fit import LensLikelihood

    basis = _basis(a, data.grid)
    return LensLikelihood(data, basis, tuple(a.lens_pix), prior_sigma=a.prior_sigma, method=a.method,
                          theta_e_max=a.grid[1]), basis


def cmd_scan(a):
    from .io import read_fits

    lo, hi, n = a.grid
    n = int(n)
    if n < 2 or not (0 < lo < hi):
        raise NsmassError(f"--grid needs 0 < LO < HI and N >= 2, got {lo} {hi} {n}")
    data = read_fits(a.image)
    lk, basis = _likelihood(a, data)
    thetas = np.linspace(lo, hi, n)
    neg2lnl, chi2 = lk.scan(thetas)
    best = lk.best_fit(lo, hi)
    out = {"theta_e": thetas.tolist(), "neg2lnl": neg2lnl.tolist(), "chi2": chi2.tolist(),
           "best": {"theta_e": best.theta_e, "err_minus": best.err_minus, "err_plus": best.err_plus,
                    "neg2lnl": best.neg2lnl, "chi2": best.chi2, "dof": best.dof,
                    "sigma_laplace": best.sigma_laplace, "reduced_chi2": best.reduced_chi2},
           "lens_pix": list(lk.lens_pix), "beta": basis.beta, "nmax": basis.n_max, "basis": basis.kind,
           "method": a.method}
    if a.plot:
        from .plots import plot_chi2_curve

        truth = data.meta.get("TRUE_TE")
        plot_chi2_curve(thetas, neg2lnl, chi2, lk.dof, a.plot, theta_true=truth, best=best.theta_e)
    if a.json:
        _print_json(out)
    else:
        print(f"{'theta_E[arcsec]':>16} {'-2lnL':>14} {'chi2':>14} {'chi2/dof':>9}")
        for t, v, c in zip(thetas, neg2lnl, chi2):
            print(f"{t:16.6f} {v:14.3f} {c:14.3f} {c / lk.dof:9.4f}")
        print(f"best theta_E = {best.theta_e:.6f} -{best.err_minus:.6f} +{best.err_plus:.6f} arcsec "
              f"(curvature sigma {best.sigma_laplace:.6f}); chi2 = {best.chi2:.1f}, dof = {best.dof}, "
              f"chi2/dof = {best.reduced_chi2:.4f}")


def cmd_mc(a):
    from .inference.montecarlo import CampaignSpec, run_campaign
    from .model.shapelets import ShapeletBasis

    cfg = _sim_config(a)
    beta = a.beta if a.beta is not None else _basis(a, cfg.grid).beta
    lo, hi = a.bracket if a.bracket else (0.5 * cfg.theta_e, 1.5 * cfg.theta_e)
    spec = CampaignSpec(sim=cfg, basis=ShapeletBasis(beta, a.nmax, a.basis), bracket=(lo, hi),
                        variance=a.variance, method=a.method, seed=a.seed)
    res = run_campaign(spec, a.realizations, checkpoint=a.checkpoint, batch=a.batch, progress=not a.no_progress)
    s = res.summary()
    at_edge = int(np.sum((res.best <= lo * 1.0001) | (res.best >= hi * 0.9999)))
    out = {**s, "best": res.best.tolist(), "theta_e_true": cfg.theta_e, "bracket": [lo, hi],
           "at_bracket_edge": at_edge, "variance": a.variance, "seed": a.seed}
    if a.json:
        _print_json(out)
    else:
        print(f"theta_E = {s['median']:.6f} -{s['err_minus']:.6f} +{s['err_plus']:.6f} arcsec "
              f"(std {s['std']:.6f}, n = {s['n']}, true {cfg.theta_e}); {at_edge} fits at the bracket edge")


def cmd_beta(a):
    from .inference.beta import evidence_beta, refregier_beta
    from .io import read_fits

    data = read_fits(a.image)
    g = data.grid
    rule = refregier_beta(g.pixscale, max(g.field))
    out = {"refregier": rule, "refregier_1sig": refregier_beta(g.pixscale, max(g.field), sig=1)}
    if a.theta_e is not None:
        best, tried = evidence_beta(data, tuple(a.lens_pix), a.theta_e, n_max=a.nmax, kind=a.basis,
                                    prior_sigma=a.prior_sigma)
        out.update({"evidence": best, "tried": [[b, v] for b, v in tried]})
    if a.json:
        _print_json(out)
    else:
        print(f"Refregier rule sqrt(pixel x field) = {rule:.5f} arcsec (1 significant figure: "
              f"{out['refregier_1sig']:g})")
        if "evidence" in out:
            print(f"evidence-maximising beta at theta_E = {a.theta_e} arcsec: {out['evidence']:.5f} arcsec")


def _print_table(t, fmt=None):
    from astropy.io import ascii

    ascii.write(t, sys.stdout, format="fixed_width_two_line", formats=fmt or {})


def cmd_pairs(a):
    from astropy import units as u
    from astropy.time import Time

    from .io import atomic_write_text
    from .survey.crossmatch import find_pairs
    from .survey.galaxies import read_galaxies
    from .survey.pulsars import load_pulsars

    radius = u.Quantity(a.radius)
    horizon = u.Quantity(a.horizon)
    if radius.unit.physical_type != "angle" or horizon.unit.physical_type != "time":
        raise NsmassError(f"--radius needs an angle (e.g. 3arcsec) and --horizon a time (e.g. 100yr), "
                          f"got {a.radius!r}, {a.horizon!r}")
    gal = read_galaxies(a.galaxies, ra=a.ra_col, dec=a.dec_col, mag=a.mag_col, size=a.size_col, name=a.name_col,
                        format=a.galaxy_format)
    psr = load_pulsars(a.psrcat)
    res = find_pairs(psr, gal, radius=radius, horizon=horizon, epoch=Time(a.epoch))
    import io as _io

    buf = _io.StringIO()
    res.write(buf, format="ascii.ecsv")
    atomic_write_text(a.out, buf.getvalue())
    fmt = {"sep_now": "%.3f", "sep_min": "%.3f", "t_closest": "%.1f", "epoch_closest": "%.1f"}
    _print_table(res, fmt)
    n_ex = int((res["status"] == "existing").sum()) if len(res) else 0
    print(f"{n_ex} existing and {len(res) - n_ex} promising pair(s) within {radius} over {horizon} "
          f"({int(res['in_gc'].sum()) if len(res) else 0} with a globular-cluster pulsar); {len(psr)} pulsars, "
          f"{int(psr['has_pm'].sum())} with proper motions; written to {a.out}", file=sys.stderr)


def cmd_swept_area(a):
    import numpy as np

    from .survey.probability import expected_galaxies, galaxy_density, swept_area

    if a.paper:
        area = a.area if a.area is not None else 26.51
        density = 115.0
        out = {"area_arcsec2": area, "density_per_arcmin2": density,
               "expected_galaxies": expected_galaxies(area, density), "inputs": "paper"}
    else:
        from .survey.pulsars import load_pulsars

        psr = load_pulsars(a.psrcat)
        pm = np.hypot(np.asarray(psr["pmra"], float), np.asarray(psr["pmdec"], float))
        te = None if a.per_pulsar else a.theta_e
        area, skipped = swept_area(pm, a.years, theta_e=te, dist_kpc=np.asarray(psr["dist"], float),
                                   mass_msun=a.mass)
        density = galaxy_density(a.mag_limit, band=a.band)
        out = {"area_arcsec2": area, "density_per_arcmin2": density,
               "expected_galaxies": expected_galaxies(area, density), "n_pulsars": len(psr),
               "n_with_pm": int(psr["has_pm"].sum()), "skipped_no_distance": skipped, "years": a.years,
               "theta_e": te, "mag_limit": a.mag_limit, "band": a.band}
    if a.json:
        _print_json(out)
    else:
        for k, v in out.items():
            print(f"{k:>22}: {v}")


def _exptime_args(p):
    p.add_argument("--mag-j", type=float, required=True, help="galaxy J magnitude")
    p.add_argument("--telescope", default="tmt", help="preset: tmt, elt, gmt, keck, jwst (default: %(default)s)")
    p.add_argument("--diameter", type=float, default=None, help="override the diameter [m]")
    p.add_argument("--obscuration", type=float, default=None, help="override the linear central obscuration")
    p.add_argument("--throughput", type=float, default=None, help="override the throughput (paper: 0.3)")
    p.add_argument("--box", type=float, default=0.284, help="analysis box side [arcsec] (default: %(default)s)")
    p.add_argument("--sky-mag", type=float, default=16.75,
                   help="sky surface brightness [J mag/arcsec^2] (paper, Mauna Kea: %(default)s)")


def _exptime(a):
    from .survey.exptime import box_fraction, get_telescope, sky_ratio

    tel = get_telescope(a.telescope, diameter_m=a.diameter, obscuration=a.obscuration, throughput=a.throughput)
    return tel, box_fraction(a.box), sky_ratio(a.mag_j, a.sky_mag, a.box)


def cmd_exptime(a):
    from .survey.exptime import exposure_time

    tel, f, ratio = _exptime(a)
    t = exposure_time(a.mag_j, a.photons, tel, box_arcsec=a.box)
    out = {"telescope": tel.name, "area_m2": tel.area_m2, "throughput": tel.throughput, "mag_j": a.mag_j,
           "photons": a.photons, "box_arcsec": a.box, "box_fraction": f, "sky_ratio": ratio,
           "seconds": t, "hours": t / 3600,
           "simulate_args": f"--photons {a.photons:.4g} --sky-ratio {ratio:.4g}"}
    if a.json:
        _print_json(out)
    else:
        print(f"{tel.name}: {a.photons:.3g} galaxy photons in the {a.box}\" box at J = {a.mag_j} take "
              f"{t / 3600:.2f} h ({f:.3f} of the light in the box; sky/galaxy = {ratio:.2f})")
        print(f"simulate it: nsmass simulate {out['simulate_args']} --theta-e 0.005 --out sim.fits")


def cmd_forecast(a):
    from .inference.montecarlo import CampaignSpec, run_campaign
    from .model.grid import PixelGrid
    from .model.shapelets import ShapeletBasis
    from .model.simulate import SimulationConfig
    from .survey.exptime import photons_in_time

    if not a.hours > 0:
        raise NsmassError(f"--hours must be > 0, got {a.hours}")
    tel, f, ratio = _exptime(a)
    npix = int(round(a.box / a.pixscale))
    npix += 1 - npix % 2
    photons = photons_in_time(a.mag_j, a.hours * 3600, tel, box_arcsec=a.box)
    cfg = SimulationConfig(theta_e=a.theta_e, lens_pix=tuple(a.lens_pix), grid=PixelGrid(npix, npix, a.pixscale),
                           photons=photons, sky_ratio=ratio)
    spec = CampaignSpec(sim=cfg, basis=ShapeletBasis(a.beta, a.nmax), bracket=(0.5 * a.theta_e, 1.5 * a.theta_e),
                        variance="data", seed=a.seed)
    res = run_campaign(spec, a.realizations, progress=not a.no_progress, desc="forecast")
    s = res.summary()
    out = {**s, "photons": photons, "sky_ratio": ratio, "hours": a.hours, "telescope": tel.name,
           "theta_e_true": a.theta_e, "frac_error": 0.5 * (s["err_minus"] + s["err_plus"]) / a.theta_e}
    if a.json:
        _print_json(out)
    else:
        print(f"{a.hours} h on {tel.name} at J = {a.mag_j}: {photons:.3g} galaxy photons in the box, sky {ratio:.2f}x; "
              f"theta_E = {s['median']:.5f} -{s['err_minus']:.5f} +{s['err_plus']:.5f} arcsec "
              f"({100 * out['frac_error']:.1f} %, mass {200 * out['frac_error']:.1f} %), {s['n']} realisations")


def cmd_reproduce(a):
    from .reproduce import run_readings, run_table1

    if a.what == "readings":
        run_readings(a.out, n=a.realizations, seed=a.seed, progress=not a.no_progress)
        print((Path(a.out) / "readings.md").read_text())
        return
    rows, fit = run_table1(a.out, n=a.realizations, seed=a.seed, method=a.method, batch=a.batch,
                           progress=not a.no_progress)
    print((Path(a.out) / "table1.md").read_text())


def cmd_demo(a):
    """Paper Fig. 1 case: simulate, fit, print theta_E with its error, write figures."""
    from .reproduce import figure_case

    out = Path(a.out)
    fit = figure_case(out, seed=a.seed)
    print(f"nsmass {__version__}: paper Fig. 1 case (theta_E = 0.005\", lens at (2.5, -2.5) pixels, seed {a.seed})")
    print(f"best-fit theta_E = {fit.theta_e:.5f} -{fit.err_minus:.5f} +{fit.err_plus:.5f} arcsec "
          f"(curvature sigma {fit.sigma_laplace:.5f})")
    print(f"residual chi2 = {fit.chi2:.1f}, -2lnL = {fit.neg2lnl:.1f}, dof = {fit.dof}, "
          f"reduced chi2 = {fit.reduced_chi2:.3f}")
    print(f"figures: {out / 'fig1_lensed_image.png'}, {out / 'fig2_chi2.png'}")


def build_parser():
    p = argparse.ArgumentParser(prog="nsmass", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"nsmass {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="simulate a lensed, noisy image (FITS: IMAGE, VARIANCE, PIXSCALE)")
    _add_sim_args(s)
    s.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    s.add_argument("--variance", choices=("data", "model"), default="data",
                   help="VARIANCE = raw counts (data, the paper) or expected counts (model)")
    s.add_argument("--out", required=True, help="output FITS path")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("scan", help="-2 ln L(theta_E) on a grid + best fit for a FITS image")
    s.add_argument("image", help="FITS with IMAGE, VARIANCE (and optional MASK) extensions and PIXSCALE")
    s.add_argument("--lens-pix", type=float, nargs=2, required=True, metavar=("X", "Y"),
                   help="lens offset from the central pixel [pixels]")
    s.add_argument("--grid", type=float, nargs=3, required=True, metavar=("LO", "HI", "N"),
                   help="theta_E grid [arcsec, arcsec, count]")
    _add_basis_args(s)
    s.add_argument("--json", action="store_true", help="JSON on stdout")
    s.add_argument("--plot", default=None, help="write the chi^2 curve to this PNG")
    s.set_defaults(func=cmd_scan)

    s = sub.add_parser("mc", help="Monte-Carlo theta_E error of a configuration")
    _add_sim_args(s)
    _add_basis_args(s)
    s.add_argument("--realizations", type=int, default=300, help="noise realisations (default: %(default)s)")
    s.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    s.add_argument("--variance", choices=("data", "model"), default="data",
                   help="sigma^2 = raw counts (data, the paper) or expected counts (model)")
    s.add_argument("--bracket", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="theta_E search range [arcsec] (default: 0.5 and 1.5 x true)")
    s.add_argument("--checkpoint", default=None, help="checkpoint .npz: resume a killed run without repeats")
    s.add_argument("--batch", type=int, default=8, help="realisations per compiled batch (default: %(default)s)")
    s.add_argument("--json", action="store_true", help="JSON on stdout")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_mc)

    s = sub.add_parser("beta", help="shapelet scale: Refregier rule and the evidence-maximising beta")
    s.add_argument("image", help="FITS image in the nsmass layout")
    s.add_argument("--lens-pix", type=float, nargs=2, default=(2.5, -2.5), metavar=("X", "Y"),
                   help="lens offset from the central pixel [pixels]")
    s.add_argument("--theta-e", type=float, default=None,
                   help="theta_E [arcsec] at which to maximise the evidence (omit: rule only)")
    s.add_argument("--nmax", type=int, default=21)
    s.add_argument("--basis", choices=("square", "triangular"), default="square")
    s.add_argument("--prior-sigma", type=float, default=None)
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_beta)

    s = sub.add_parser("pairs", help="pulsar x galaxy cross-match: existing and promising pairs (ECSV)")
    s.add_argument("--galaxies", required=True, help="galaxy catalogue (FITS, VOTable, ECSV, CSV)")
    s.add_argument("--psrcat", default=None, help="local psrcat.db (default: psrqpy's online download)")
    s.add_argument("--radius", default="3arcsec", help="pair radius (default: %(default)s)")
    s.add_argument("--horizon", default="100yr", help="look-ahead for promising pairs (default: %(default)s)")
    s.add_argument("--epoch", default="J2000", help="galaxy catalogue epoch (default: %(default)s)")
    s.add_argument("--ra-col", default="ra", help="RA column [deg] (default: %(default)s)")
    s.add_argument("--dec-col", default="dec", help="Dec column [deg] (default: %(default)s)")
    s.add_argument("--mag-col", default=None)
    s.add_argument("--size-col", default=None)
    s.add_argument("--name-col", default=None)
    s.add_argument("--galaxy-format", default=None, help="astropy table format if not guessed")
    s.add_argument("--out", default="pairs.ecsv")
    s.set_defaults(func=cmd_pairs)

    s = sub.add_parser("swept-area", help="sky area swept by the pulsars and the expected number of galaxies")
    s.add_argument("--psrcat", default=None, help="local psrcat.db (default: online)")
    s.add_argument("--years", type=float, default=15.0, help="time span [yr] (paper: %(default)s)")
    s.add_argument("--theta-e", type=float, default=0.01, help="fixed theta_E [arcsec] (paper: %(default)s)")
    s.add_argument("--per-pulsar", action="store_true", help="theta_E per pulsar from DIST and --mass instead")
    s.add_argument("--mass", type=float, default=1.4, help="assumed mass [Msun] with --per-pulsar")
    s.add_argument("--mag-limit", type=float, default=24.48, help="survey limit (paper: J = %(default)s)")
    s.add_argument("--band", choices=("J", "K"), default="J")
    s.add_argument("--paper", action="store_true", help="use the paper's inputs (26.51 arcsec^2, 115 arcmin^-2)")
    s.add_argument("--area", type=float, default=None, help="with --paper: area [arcsec^2]")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_swept_area)

    s = sub.add_parser("exptime", help="time to collect a galaxy photon count in the analysis box")
    _exptime_args(s)
    s.add_argument("--photons", type=float, default=1.4e8, help="target galaxy photons in the box (paper: %(default)s)")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_exptime)

    s = sub.add_parser("forecast", help="MC theta_E error for a galaxy magnitude and an exposure time")
    _exptime_args(s)
    s.add_argument("--hours", type=float, required=True, help="exposure [h]")
    s.add_argument("--theta-e", type=float, default=0.005, help="true theta_E [arcsec] (default: %(default)s)")
    s.add_argument("--lens-pix", type=float, nargs=2, default=(2.5, -2.5), metavar=("X", "Y"))
    s.add_argument("--pixscale", type=float, default=0.004)
    s.add_argument("--beta", type=float, default=0.03)
    s.add_argument("--nmax", type=int, default=21)
    s.add_argument("--realizations", type=int, default=100)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", action="store_true")
    s.add_argument("--no-progress", action="store_true")
    s.set_defaults(func=cmd_forecast)

    s = sub.add_parser("reproduce", help="reproduce the paper's results")
    s.add_argument("what", choices=("table1", "readings"),
                   help="table1: Table 1 + Fig. 1 + Fig. 2; readings: the Fig. 1 case's MC error and chi^2 under "
                        "the plausible readings of the paper's text")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--realizations", type=int, default=300, help="per case (default: %(default)s)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--method", choices=("fast", "direct"), default="fast")
    s.add_argument("--batch", type=int, default=8)
    s.add_argument("--no-progress", action="store_true")
    s.set_defaults(func=cmd_reproduce)

    from .cli_bayes import add_parsers

    add_parsers(sub)

    s = sub.add_parser("demo", help="simulate the paper's Fig. 1 case, fit it, print theta_E, write figures")
    s.add_argument("--out", default="nsmass-out", help="output folder (default: %(default)s)")
    s.add_argument("--seed", type=int, default=1)
    s.set_defaults(func=cmd_demo)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    enable_x64()
    try:
        args.func(args)
    except NsmassError as exc:
        print(f"nsmass {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
