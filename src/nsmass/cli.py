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


def _sim_config(a):
    from .model.grid import PixelGrid
    from .model.simulate import SimulationConfig, SourceProfile

    grid = PixelGrid(a.npix, a.npix, a.pixscale)
    r_c = 2 * a.pixscale if a.r_c is None else a.r_c
    return SimulationConfig(theta_e=a.theta_e, lens_pix=tuple(a.lens_pix), grid=grid,
                            source=SourceProfile("devauc_core", r_e=a.r_e, r_c=r_c), photons=a.photons,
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
