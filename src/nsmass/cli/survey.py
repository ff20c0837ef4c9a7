"""``pairs``, ``swept-area``, ``exptime``, ``forecast``: finding lenses and planning
observations (paper Sect. 4)."""

import io
import sys
from pathlib import Path

import numpy as np

from ..errors import InputError
from .options import (PAPER, add_campaign_light_args, add_dm_model_arg, add_psf_args, check_output_file, finite_float,
                      nonneg_float, positive_float, positive_int, print_json, seed_int, warn)
from .vocabulary import alias, canonical, parse_epoch, quantity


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


def cmd_pairs(a):
    from ..observation.io import atomic_write_text
    from ..survey.crossmatch import find_pairs
    from ..survey.galaxies import read_galaxies
    from ..survey.pulsars import load_pulsars

    radius = _quantity(a.radius, "angle", "--radius", "3arcsec")
    horizon = _quantity(a.horizon, "time", "--horizon", "100yr")
    epoch = parse_epoch(a.epoch, "--epoch")
    check_output_file(a.out, "--out", inputs=[("--galaxies", a.galaxies), ("--psrcat", a.psrcat)])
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


def _exptime_args(p, mag_required=True):
    p.add_argument("--mag-j", type=finite_float, required=mag_required, default=None,
                   help="galaxy total J magnitude [mag]" + ("" if mag_required else
                                                            " (with --pairs: for rows without a mag column)"))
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


def _exptime(a, mag_j=None):
    from ..survey.exptime import box_fraction, get_telescope, sky_ratio

    tel = get_telescope(a.telescope, diameter_m=a.diameter, obscuration=a.obscuration, throughput=a.throughput)
    return tel, box_fraction(a.box), sky_ratio(a.mag_j if mag_j is None else mag_j, a.sky_mag, a.box)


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


def _forecast_one(a, theta_e, lens_pix, mag_j, distance_frac_err, desc="forecast"):
    """One MC forecast campaign: the JSON-able result and its warnings."""
    from ..inference.montecarlo import CampaignSpec, run_campaign
    from ..model.pixels import PixelGrid
    from ..model.shapelets import ShapeletBasis
    from ..model.simulate import SimulationConfig
    from ..survey.exptime import photons_in_time
    from .fitting import campaign_checks, run_with_interrupt, telescope

    tel, f, ratio = _exptime(a, mag_j)
    npix = int(round(a.box / a.pixscale))
    npix += 1 - npix % 2
    photons = photons_in_time(mag_j, a.hours * 3600, tel, box_arcsec=a.box)
    cfg = SimulationConfig(theta_e=theta_e, lens_pix=tuple(lens_pix), grid=PixelGrid(npix, npix, a.pixscale),
                           photons=photons, sky_ratio=ratio, lens_flux=a.lens_flux)
    cfg, fit_psf, sim_psf = telescope(a, cfg)
    lens_light = None if a.lens_light == "none" else a.lens_light
    lo, hi = 0.5 * theta_e, 1.5 * theta_e
    method = "fast"
    spec = CampaignSpec(sim=cfg, basis=ShapeletBasis(a.beta, a.nmax), bracket=(lo, hi), variance="data",
                        seed=a.seed, method=method, psf=fit_psf, sim_psf=sim_psf, lens_light=lens_light)
    res = run_with_interrupt(lambda: run_campaign(spec, a.realizations, progress=not a.no_progress, desc=desc),
                             a.realizations, None)
    s = res.summary()
    checks, warns = campaign_checks(res, theta_e, lo, hi)
    theta_rel = s["scatter"] / theta_e  # nsmass.inference.rules: half the 16-84 range
    mass_rel = float(np.hypot(2 * theta_rel, distance_frac_err))  # M ∝ theta_E^2 D_L
    out = {**s, "photons": photons, "sky_ratio": ratio, "hours": a.hours, "telescope": tel.name, "mag_j": mag_j,
           "theta_e_true": theta_e, "frac_error": theta_rel, "theta_rel_err": theta_rel,
           "distance_rel_err": distance_frac_err, "mass_rel_err": mass_rel, **checks, "method": method,
           "psf": None if fit_psf is None else fit_psf.name, "lens_light": a.lens_light,
           "lens_flux_true": a.lens_flux, "warnings": warns}
    return out, warns


def cmd_forecast(a):
    from astropy import units as u

    a.distance_frac_err = float(a.distance_err.to_value(u.dimensionless_unscaled))
    if a.distance_frac_err < 0:
        raise InputError(f"--distance-err must be >= 0, got {a.distance_err}")
    if a.pairs is not None:
        return _forecast_pairs(a)
    if a.mag_j is None:
        raise InputError("forecast needs --mag-j (the galaxy's J magnitude), or --pairs TABLE")
    out, warns = _forecast_one(a, a.theta_e, a.lens_pix, a.mag_j, a.distance_frac_err)
    for w in warns:
        warn("forecast", w)
    if a.json:
        print_json(out)
    else:
        tel_name, photons, ratio = out["telescope"], out["photons"], out["sky_ratio"]
        print(f"{a.hours} h on {tel_name} at J = {a.mag_j}: {photons:.3g} galaxy photons in the box, sky {ratio:.2f}x; "
              f"theta_E = {out['median']:.5f} -{out['err_minus']:.5f} +{out['err_plus']:.5f} arcsec "
              f"({100 * out['theta_rel_err']:.1f} %); mass {100 * out['mass_rel_err']:.1f} % with a "
              f"{100 * a.distance_frac_err:.0f} % distance; {out['n']} realisations"
              + ("  [UNRELIABLE: see the warnings]" if warns else ""))


PAIR_COLUMNS = ("pulsar", "galaxy", "status", "sep_min", "epoch_closest")


def _read_pairs(path):
    from astropy.table import Table

    try:
        t = Table.read(path, format="ascii.ecsv")
    except FileNotFoundError:
        raise InputError(f"no such pairs table: {path}") from None
    except Exception as exc:  # astropy raises many kinds on a malformed table
        raise InputError(f"{path} is not an ECSV pairs table written by nsmass pairs: {exc}") from None
    missing = [c for c in PAIR_COLUMNS if c not in t.colnames]
    if missing:
        raise InputError(f"{path} lacks the column(s) {', '.join(missing)} of an nsmass pairs table")
    if len(t) == 0:
        raise InputError(f"{path} has no pairs")
    return t


def _pair_geometry(b_arcsec, pixscale, npix):
    """Lens offset [pixels] at an impact parameter ``b`` [arcsec]: |z| = b, half a pixel off
    the row of pixel centres (never on one); None when it falls outside the box."""
    r = b_arcsec / pixscale
    if r > npix // 2 - 1:
        return None
    y = 0.5
    x = float(np.sqrt(max(r * r - y * y, 0.0)))
    return (x, y)


def _forecast_pairs(a):
    """For every pair of a ``pairs`` table: closest approach, the expected theta_E from the
    pulsar's distance (psrcat parallax or DM) and --mass, and the forecast mass precision."""
    from astropy.table import Table

    from ..observation.ephemeris import from_psrcat
    from ..observation.io import atomic_write_text
    from ..units import theta_e_from_mass

    check_output_file(a.out, "--out", inputs=[("--pairs", a.pairs), ("--psrcat", a.psrcat)])  # (before reading)
    if a.psrcat is not None and not Path(a.psrcat).is_file():  # (else every pair would fail, one by one)
        raise InputError(f"no such psrcat database: --psrcat {a.psrcat}")
    t = _read_pairs(a.pairs)
    npix = int(round(a.box / a.pixscale))
    npix += 1 - npix % 2
    rows = []
    for r in t:
        name, gal = str(r["pulsar"]), str(r["galaxy"])
        b = float(r["sep_min"])
        row = {"pulsar": name, "galaxy": gal, "status": str(r["status"]), "sep_min_arcsec": b,
               "epoch_closest": float(r["epoch_closest"]), "distance_pc": None, "distance_source": None,
               "distance_rel_err": None, "theta_e_expected": None, "lens_pix": None, "forecast": None, "reason": None}
        rows.append(row)
        try:
            eph = from_psrcat(name, a.psrcat)
        except InputError as exc:
            row["reason"] = str(exc)
            continue
        try:
            got = eph.distance_prior(a.dm_model)
        except InputError as exc:  # e.g. NE2025 gives only a lower limit on this sightline
            row["reason"] = str(exc)
            continue
        if got is None:
            row["reason"] = eph.no_distance_reason(a.dm_model)
            continue
        dp, why = got
        if dp.kind == "parallax":
            d, frac = 1000.0 / dp.value, dp.error / dp.value
        else:
            d, frac = dp.value, dp.error
        theta = float(theta_e_from_mass(a.mass, d))
        row.update(distance_pc=d, distance_source=why, distance_rel_err=frac, theta_e_expected=theta)
        z = _pair_geometry(b, a.pixscale, npix)
        mag = float(r["mag"]) if "mag" in t.colnames and np.isfinite(float(r["mag"])) else a.mag_j
        if z is None:
            row["reason"] = (f"the closest approach ({b:.3g}\") lies outside the {a.box:g}\" analysis box: the lensing "
                             "signal there is not what this forecast models")
            continue
        if mag is None:
            row["reason"] = "no galaxy magnitude (a mag column in the table, or --mag-j)"
            continue
        row["lens_pix"] = list(z)
        print(f"{name} x {gal}: closest approach {b:.3g}\" at {row['epoch_closest']:.1f}, D = {d:.0f} pc "
              f"({why}), theta_E = {1e3 * theta:.2f} mas for {a.mass:g} Msun", file=sys.stderr)
        out, warns = _forecast_one(a, theta, z, mag, frac, desc=f"{name}")
        row["forecast"] = out
        for w in warns:
            warn("forecast", f"{name} x {gal}: {w}")
    if a.out:
        tab = Table(rows=[{k: (v if v is not None else np.nan) for k, v in
                           {"pulsar": r["pulsar"], "galaxy": r["galaxy"], "status": r["status"],
                            "epoch_closest": r["epoch_closest"], "sep_min": r["sep_min_arcsec"],
                            "distance_pc": r["distance_pc"], "theta_e_expected": r["theta_e_expected"],
                            "theta_rel_err": r["forecast"]["theta_rel_err"] if r["forecast"] else None,
                            "mass_rel_err": r["forecast"]["mass_rel_err"] if r["forecast"] else None}.items()}
                          for r in rows])
        buf = io.StringIO()
        tab.write(buf, format="ascii.ecsv")
        atomic_write_text(a.out, buf.getvalue())
    if a.json:
        print_json({"pairs": rows, "mass": a.mass, "hours": a.hours})
        return
    head = ("pulsar", "galaxy", "closest", 'b["]', "D[pc]", "theta_E[mas]", "sigma_M/M")
    print(f"{head[0]:>12} {head[1]:>10} {head[2]:>8} {head[3]:>7} {head[4]:>7} {head[5]:>12} {head[6]:>9}")
    for r in rows:
        f = r["forecast"]
        print(f"{r['pulsar']:>12} {r['galaxy']:>10} {r['epoch_closest']:8.1f} {r['sep_min_arcsec']:7.3f} "
              f"{'-' if r['distance_pc'] is None else format(r['distance_pc'], '7.0f'):>7} "
              f"{'-' if r['theta_e_expected'] is None else format(1e3 * r['theta_e_expected'], '12.2f'):>12} "
              f"{'-' if f is None else format(f['mass_rel_err'], '9.1%'):>9}"
              + ("" if r["reason"] is None else f"  ({r['reason']})"))


def cmd_distance(a):
    """Every distance the timing and the DM give for one pulsar, their log-normal widths, and
    the prior ``sample`` would take from them (the same rule, ``--dm-model`` included)."""
    from ..observation.distance import NE2025_SIGMA_LN, YMW16_SIGMA_LN, ne2025_distance_pc
    from ..observation.ephemeris import from_par, from_psrcat
    from ..units import theta_e_from_mass

    if a.par is not None and a.psrcat is not None:
        raise InputError("--psrcat is the catalogue for --pulsar NAME")
    eph = from_par(a.par) if a.par is not None else from_psrcat(a.pulsar, a.psrcat)
    px, pxe = eph.parallax_mas, eph.parallax_err_mas
    out = {"pulsar": eph.label, "origin": eph.origin, "dm": eph.dm, "parallax_mas": px, "parallax_err_mas": pxe,
           "parallax_distance_pc": 1000.0 / px if px and px > 0 else None,
           "ne2025_pc": None, "ne2025_sigma_ln": NE2025_SIGMA_LN, "ne2025_note": None, "parallax_note": None,
           "ymw16_pc": 1000.0 * eph.dist_dm_kpc if eph.dist_dm_kpc else None, "ymw16_sigma_ln": YMW16_SIGMA_LN,
           "prior": None, "distance_pc": None, "mass": a.mass, "theta_e_expected": None}
    if eph.dm is not None and eph.dm > 0:
        try:
            out["ne2025_pc"] = ne2025_distance_pc(eph.ra_deg, eph.dec_deg, eph.dm)
        except InputError as exc:  # mwprop missing, or only a lower limit on this sightline
            out["ne2025_note"] = str(exc)
    else:
        out["ne2025_note"] = ("no DM" if eph.dm is None else
                              f"DM = {eph.dm:g} pc cm^-3 is not positive: no DM distance (a catalogue error?)")
    if px is not None and px <= 0:
        out["parallax_note"] = f"the parallax {px:g} mas is not positive: no parallax distance"
    try:
        got = eph.distance_prior(a.dm_model)
    except InputError as exc:
        got, out["prior"] = None, str(exc)
    if got is None:
        out["prior"] = out["prior"] or eph.no_distance_reason(a.dm_model) + ": sample needs --distance-pc"
    else:
        dp, out["prior"] = got
        out["distance_pc"] = dp.median_pc
        out["theta_e_expected"] = float(theta_e_from_mass(a.mass, dp.median_pc))
    if a.json:
        print_json(out)
        return 0

    def pc(v):
        return "-" if v is None else f"{v:.0f} pc"

    print(f"{eph.label} ({eph.origin}): DM = {'-' if eph.dm is None else format(eph.dm, 'g')} pc cm^-3")
    print(f"  parallax        {pc(out['parallax_distance_pc'])}"
          + (f"  (PX = {px:g} +- {pxe:g} mas)" if px and pxe else "")
          + (f"  [{out['parallax_note']}]" if out.get("parallax_note") else ""))
    print(f"  NE2025 (DM)     {pc(out['ne2025_pc'])}  (log-normal sigma_ln = {NE2025_SIGMA_LN})"
          + (f"  [{out['ne2025_note']}]" if out["ne2025_note"] else ""))
    print(f"  YMW16 (psrcat)  {pc(out['ymw16_pc'])}  (log-normal sigma_ln = {YMW16_SIGMA_LN})")
    print(f"sample's distance prior (--dm-model {a.dm_model}): {out['prior']}")
    if out["theta_e_expected"] is not None:
        print(f"expected theta_E for {a.mass:g} Msun at {out['distance_pc']:.0f} pc: "
              f"{1e3 * out['theta_e_expected']:.2f} mas")
    return 0


def add_parsers(sub, fmt):
    from astropy import units as u

    s = sub.add_parser("distance", help="a pulsar's distances (timing parallax, NE2025 from its DM, psrcat's "
                                        "YMW16) and the distance prior sample takes from them", formatter_class=fmt)
    g = s.add_mutually_exclusive_group(required=True)
    g.add_argument("--pulsar", default=None, metavar="NAME", help="J or B name in the ATNF catalogue (default: none)")
    g.add_argument("--par", default=None, metavar="FILE",
                   help="a timing solution (.par, read with PINT) (default: none)")
    s.add_argument("--psrcat", default=None, metavar="DB",
                   help="a local psrcat.db for --pulsar (default: online through psrqpy)")
    add_dm_model_arg(s, "the prior sample would take without a parallax")
    s.add_argument("--mass", type=positive_float, default=1.4,
                   help="mass for the expected theta_E at that distance [Msun] (default: %(default)s)")
    s.add_argument("--json", action="store_true", help="JSON on stdout")
    s.set_defaults(func=cmd_distance)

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

    s = sub.add_parser("forecast", help="MC theta_E and mass error for a galaxy magnitude and an exposure time, "
                                        "or for every pair of an nsmass pairs table", formatter_class=fmt)
    _exptime_args(s, mag_required=False)
    s.add_argument("--pairs", default=None, metavar="TABLE",
                   help="an ECSV table from nsmass pairs: for each pair, the closest approach, theta_E expected from "
                        "the pulsar's catalogue distance (parallax, else DM) and --mass, and the forecast mass "
                        "precision at that impact parameter (default: one configuration from the flags)")
    s.add_argument("--psrcat", default=None, help="with --pairs: local psrcat.db (default: psrqpy online)")
    add_dm_model_arg(s, "with --pairs, for a pulsar without a parallax")
    s.add_argument("--mass", type=positive_float, default=1.4, help="with --pairs: the assumed mass [Msun]")
    s.add_argument("--out", default=None, help="with --pairs: write the forecast table (ECSV) here (default: none)")
    s.add_argument("--hours", type=positive_float, required=True, help="exposure [h]")
    s.add_argument("--theta-e", type=positive_float, default=0.005, help="true theta_E [arcsec] (default: %(default)s)")
    s.add_argument("--lens-pix", type=finite_float, nargs=2, default=(2.5, -2.5), metavar=("X", "Y"),
                   help="lens offset from the central pixel [pixels] " + PAPER)
    canonical(s, "--distance-err", 0.1 * u.dimensionless_unscaled, type=quantity(("%",), "10%, 0.1"), metavar="Q",
              help="1-sigma error of the lens distance as a fraction (10%%, or 0.1), added in quadrature to 2 "
                   "sigma_theta/theta for the mass error (default: 10%%, a VLBI-parallax distance; 20-40%% for a DM "
                   "distance)")
    alias(s, "--distance-frac-err", "--distance-err", convert=lambda v, a: v * u.dimensionless_unscaled,
          type=finite_float)
    s.add_argument("--pixscale", type=positive_float, default=0.004, help="pixel size [arcsec] " + PAPER)
    s.add_argument("--beta", type=positive_float, default=0.03, help="shapelet scale [arcsec] " + PAPER)
    s.add_argument("--nmax", type=positive_int, default=21, help="maximum shapelet order per axis " + PAPER)
    s.add_argument("--realizations", type=positive_int, default=100, help="noise realisations (default: %(default)s)")
    s.add_argument("--seed", type=seed_int, default=0, help="random seed (default: %(default)s)")
    add_psf_args(s, presets=True)
    add_campaign_light_args(s)
    s.add_argument("--json", action="store_true", help="JSON on stdout")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_forecast)
