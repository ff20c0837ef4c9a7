"""``pairs``, ``swept-area``, ``exptime``, ``forecast``: finding lenses and planning
observations (paper Sect. 4)."""

import io
import sys

import numpy as np

from ..errors import InputError
from .options import (PAPER, add_psf_args, check_output_file, finite_float, nonneg_float, positive_float,
                      positive_int, print_json, seed_int, warn)


def _print_table(t, fmt=None):
    from astropy.io import ascii

    ascii.write(t, sys.stdout, format="fixed_width_two_line", formats=fmt or {})


def _quantity(text, kind, flag, example):
    from astropy import units as u

    try:
        q = u.Quantity(text)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{flag} {text!r} is not a quantity with a unit (e.g. {example})") from exc
    if q.unit.physical_type != kind or not np.isfinite(q.value) or q.value <= 0:
        raise InputError(f"{flag} needs a positive {kind} (e.g. {example}), got {text!r}")
    return q


def _epoch(text):
    from astropy.time import Time

    try:
        return Time(text)
    except (TypeError, ValueError) as exc:
        raise InputError(f"--epoch {text!r} is not a date astropy understands (e.g. J2000, 2025-06-01, "
                         "or an MJD with format mjd)") from exc


def cmd_pairs(a):
    from ..io import atomic_write_text
    from ..survey.crossmatch import find_pairs
    from ..survey.galaxies import read_galaxies
    from ..survey.pulsars import load_pulsars

    radius = _quantity(a.radius, "angle", "--radius", "3arcsec")
    horizon = _quantity(a.horizon, "time", "--horizon", "100yr")
    epoch = _epoch(a.epoch)
    check_output_file(a.out)
    gal = read_galaxies(a.galaxies, ra=a.ra_col, dec=a.dec_col, mag=a.mag_col, size=a.size_col, name=a.name_col,
                        format=a.galaxy_format)
    psr = load_pulsars(a.psrcat)
    res = find_pairs(psr, gal, radius=radius, horizon=horizon, epoch=epoch)
    if a.out:
        buf = io.StringIO()
        res.write(buf, format="ascii.ecsv")
        atomic_write_text(a.out, buf.getvalue())
    fmt = {"sep_now": "%.3f", "sep_min": "%.3f", "t_closest": "%.1f", "epoch_closest": "%.1f"}
    _print_table(res, fmt)
    n_ex = int((res["status"] == "existing").sum()) if len(res) else 0
    print(f"{n_ex} existing and {len(res) - n_ex} promising pair(s) within {radius} over {horizon} "
          f"({int(res['in_gc'].sum()) if len(res) else 0} with a globular-cluster pulsar); {len(psr)} pulsars, "
          f"{int(psr['has_pm'].sum())} with proper motions" + (f"; written to {a.out}" if a.out else ""),
          file=sys.stderr)


def cmd_swept_area(a):
    from ..survey.probability import expected_galaxies, galaxy_density, swept_area

    if a.paper:
        area = a.area if a.area is not None else 26.51
        density = 115.0
        out = {"area_arcsec2": area, "density_per_arcmin2": density,
               "expected_galaxies": expected_galaxies(area, density), "inputs": "paper"}
    else:
        from ..survey.pulsars import load_pulsars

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
        print_json(out)
    else:
        for k, v in out.items():
            print(f"{k:>22}: {v}")


def _exptime_args(p):
    p.add_argument("--mag-j", type=finite_float, required=True, help="galaxy total J magnitude [mag]")
    p.add_argument("--telescope", default="tmt", help="preset: tmt, elt, gmt, keck, jwst (default: %(default)s)")
    p.add_argument("--diameter", type=positive_float, default=None, help="override the diameter [m] (default: preset's)")
    p.add_argument("--obscuration", type=nonneg_float, default=None,
                   help="override the linear central obscuration [fraction of the diameter] (default: preset's)")
    p.add_argument("--throughput", type=positive_float, default=None,
                   help="override the throughput [fraction] (default: preset's; paper: 0.3)")
    p.add_argument("--box", type=positive_float, default=0.284,
                   help="analysis box side [arcsec] (default: %(default)s, the paper's 71 x 0.004\"; its Table 4 "
                        "uses 0.28)")
    p.add_argument("--sky-mag", type=finite_float, default=16.75,
                   help="sky surface brightness [J mag/arcsec^2] (paper, Mauna Kea: %(default)s)")


def _exptime(a):
    from ..survey.exptime import box_fraction, get_telescope, sky_ratio

    tel = get_telescope(a.telescope, diameter_m=a.diameter, obscuration=a.obscuration, throughput=a.throughput)
    return tel, box_fraction(a.box), sky_ratio(a.mag_j, a.sky_mag, a.box)


def cmd_exptime(a):
    from ..survey.exptime import exposure_time

    tel, f, ratio = _exptime(a)
    t = exposure_time(a.mag_j, a.photons, tel, box_arcsec=a.box)
    out = {"telescope": tel.name, "area_m2": tel.area_m2, "throughput": tel.throughput, "mag_j": a.mag_j,
           "photons": a.photons, "box_arcsec": a.box, "box_fraction": f, "sky_ratio": ratio,
           "seconds": t, "hours": t / 3600,
           "simulate_args": f"--photons {a.photons:.4g} --sky-ratio {ratio:.4g}"}
    if a.json:
        print_json(out)
    else:
        print(f"{tel.name}: {a.photons:.3g} galaxy photons in the {a.box}\" box at J = {a.mag_j} take "
              f"{t / 3600:.2f} h ({f:.3f} of the light in the box; sky/galaxy = {ratio:.2f})")
        print(f"simulate it: nsmass simulate {out['simulate_args']} --theta-e 0.005 --out sim.fits")


def cmd_forecast(a):
    from ..inference.montecarlo import CampaignSpec, run_campaign
    from ..model.grid import PixelGrid
    from ..model.shapelets import ShapeletBasis
    from ..model.simulate import SimulationConfig
    from ..survey.exptime import photons_in_time
    from .fitting import campaign_checks, run_with_interrupt, telescope

    if a.distance_frac_err < 0:
        raise InputError(f"--distance-frac-err must be >= 0, got {a.distance_frac_err}")
    tel, f, ratio = _exptime(a)
    npix = int(round(a.box / a.pixscale))
    npix += 1 - npix % 2
    photons = photons_in_time(a.mag_j, a.hours * 3600, tel, box_arcsec=a.box)
    cfg = SimulationConfig(theta_e=a.theta_e, lens_pix=tuple(a.lens_pix), grid=PixelGrid(npix, npix, a.pixscale),
                           photons=photons, sky_ratio=ratio, lens_flux=a.lens_flux)
    cfg, fit_psf, sim_psf = telescope(a, cfg)
    lens_light = None if a.lens_light == "none" else a.lens_light
    lo, hi = 0.5 * a.theta_e, 1.5 * a.theta_e
    method = "fast"
    spec = CampaignSpec(sim=cfg, basis=ShapeletBasis(a.beta, a.nmax), bracket=(lo, hi), variance="data",
                        seed=a.seed, method=method, psf=fit_psf, sim_psf=sim_psf, lens_light=lens_light)
    res = run_with_interrupt(lambda: run_campaign(spec, a.realizations, progress=not a.no_progress, desc="forecast"),
                             a.realizations, None)
    s = res.summary()
    checks, warns = campaign_checks(res, a.theta_e, lo, hi)
    theta_rel = 0.5 * (s["err_minus"] + s["err_plus"]) / a.theta_e
    mass_rel = float(np.hypot(2 * theta_rel, a.distance_frac_err))  # M ∝ theta_E^2 D_L
    for w in warns:
        warn("forecast", w)
    out = {**s, "photons": photons, "sky_ratio": ratio, "hours": a.hours, "telescope": tel.name,
           "theta_e_true": a.theta_e, "frac_error": theta_rel, "theta_rel_err": theta_rel,
           "distance_rel_err": a.distance_frac_err, "mass_rel_err": mass_rel, **checks, "method": method,
           "psf": None if fit_psf is None else fit_psf.name, "lens_light": a.lens_light,
           "lens_flux_true": a.lens_flux, "warnings": warns}
    if a.json:
        print_json(out)
    else:
        print(f"{a.hours} h on {tel.name} at J = {a.mag_j}: {photons:.3g} galaxy photons in the box, sky {ratio:.2f}x; "
              f"theta_E = {s['median']:.5f} -{s['err_minus']:.5f} +{s['err_plus']:.5f} arcsec "
              f"({100 * theta_rel:.1f} %); mass {100 * mass_rel:.1f} % with a {100 * a.distance_frac_err:.0f} % "
              f"distance; {s['n']} realisations" + ("  [UNRELIABLE: see the warnings]" if warns else ""))


def add_parsers(sub, fmt):
    s = sub.add_parser("pairs", help="pulsar x galaxy cross-match: existing and promising pairs (ECSV)",
                       formatter_class=fmt)
    s.add_argument("--galaxies", required=True, help="galaxy catalogue (FITS, VOTable, ECSV, CSV)")
    s.add_argument("--psrcat", default=None, help="local psrcat.db (default: psrqpy's online download)")
    s.add_argument("--radius", default="3arcsec", help="pair radius, an angle with its unit (default: %(default)s)")
    s.add_argument("--horizon", default="100yr",
                   help="look-ahead for promising pairs, a time with its unit (default: %(default)s)")
    s.add_argument("--epoch", default="J2000", help="galaxy catalogue epoch (default: %(default)s)")
    s.add_argument("--ra-col", default="ra", help="RA column [deg] (default: %(default)s)")
    s.add_argument("--dec-col", default="dec", help="Dec column [deg] (default: %(default)s)")
    s.add_argument("--mag-col", default=None, help="magnitude column [mag] (default: none)")
    s.add_argument("--size-col", default=None, help="size column [arcsec] (default: none)")
    s.add_argument("--name-col", default=None, help="name column (default: gal0, gal1, ...)")
    s.add_argument("--galaxy-format", default=None, help="astropy table format if not guessed (default: guessed)")
    s.add_argument("--out", default=None, help="write the pairs to this ECSV file (default: print only)")
    s.set_defaults(func=cmd_pairs)

    s = sub.add_parser("swept-area", help="sky area swept by the pulsars and the expected number of galaxies",
                       formatter_class=fmt)
    s.add_argument("--psrcat", default=None, help="local psrcat.db (default: psrqpy's online download)")
    s.add_argument("--years", type=positive_float, default=15.0, help="time span [yr] (paper: %(default)s)")
    s.add_argument("--theta-e", type=positive_float, default=0.01,
                   help="fixed theta_E [arcsec] (paper: %(default)s)")
    s.add_argument("--per-pulsar", action="store_true", help="theta_E per pulsar from DIST and --mass instead")
    s.add_argument("--mass", type=positive_float, default=1.4,
                   help="assumed mass [Msun] with --per-pulsar (default: %(default)s)")
    s.add_argument("--mag-limit", type=finite_float, default=24.48, help="survey limit [mag] (paper: J = %(default)s)")
    s.add_argument("--band", choices=("J", "K"), default="J", help="band of --mag-limit (default: %(default)s)")
    s.add_argument("--paper", action="store_true", help="use the paper's inputs (26.51 arcsec^2, 115 arcmin^-2)")
    s.add_argument("--area", type=positive_float, default=None,
                   help="with --paper: area [arcsec^2] (default: the paper's 26.51)")
    s.add_argument("--json", action="store_true", help="JSON on stdout")
    s.set_defaults(func=cmd_swept_area)

    s = sub.add_parser("exptime", help="time to collect a galaxy photon count in the analysis box",
                       formatter_class=fmt)
    _exptime_args(s)
    s.add_argument("--photons", type=positive_float, default=1.4e8,
                   help="target galaxy photons in the box [count] (paper: %(default)s)")
    s.add_argument("--json", action="store_true", help="JSON on stdout")
    s.set_defaults(func=cmd_exptime)

    s = sub.add_parser("forecast", help="MC theta_E and mass error for a galaxy magnitude and an exposure time",
                       formatter_class=fmt)
    _exptime_args(s)
    s.add_argument("--hours", type=positive_float, required=True, help="exposure [h]")
    s.add_argument("--theta-e", type=positive_float, default=0.005, help="true theta_E [arcsec] (default: %(default)s)")
    s.add_argument("--lens-pix", type=finite_float, nargs=2, default=(2.5, -2.5), metavar=("X", "Y"),
                   help="lens offset from the central pixel [pixels] " + PAPER)
    s.add_argument("--distance-frac-err", type=finite_float, default=0.1,
                   help="fractional 1-sigma error of the lens distance, added in quadrature to 2 sigma_theta/theta "
                        "for the mass error (default: %(default)s, a VLBI-parallax distance; ~0.2-0.4 for a DM "
                        "distance)")
    s.add_argument("--pixscale", type=positive_float, default=0.004, help="pixel size [arcsec] " + PAPER)
    s.add_argument("--beta", type=positive_float, default=0.03, help="shapelet scale [arcsec] " + PAPER)
    s.add_argument("--nmax", type=positive_int, default=21, help="maximum shapelet order per axis " + PAPER)
    s.add_argument("--realizations", type=positive_int, default=100, help="noise realisations (default: %(default)s)")
    s.add_argument("--seed", type=seed_int, default=0, help="random seed (default: %(default)s)")
    add_psf_args(s, presets=True)
    s.add_argument("--lens-flux", type=nonneg_float, default=0.0,
                   help="photons from the lens itself in the simulated images (default: %(default)s, a dark lens)")
    s.add_argument("--lens-light", choices=("none", "point"), default="none",
                   help="fit the lens's light as a point source (its flux marginalised) (default: %(default)s)")
    s.add_argument("--json", action="store_true", help="JSON on stdout")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_forecast)
