"""What every command shares: argument types that refuse NaN, infinities and
non-integers at parse time, the simulation/basis flag groups, output-path checks made
before any computation, and null-safe JSON."""

import argparse
import math
import os
import sys
from pathlib import Path

from ..errors import InputError
from ..model.bands import BANDS_UM, DIAMETER_M
from ..observation.io import json_safe

PAPER = "(Tian & Mao 2012 default: %(default)s)"
SEED_MAX = 2**32 - 1


# --------------------------------------------------------------------------- help
class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Appends ``(default: X)`` to every option whose help does not state it already."""

    def _get_help_string(self, action):
        h = action.help or ""
        if "%(default)" in h or "default" in h.lower() or action.default in (None, argparse.SUPPRESS, False):
            return h
        if action.option_strings or action.nargs in ("?", "*"):
            h += " (default: %(default)s)"
        return h


# --------------------------------------------------------------------------- types
def finite_float(text):
    """A finite float (NaN and +-inf are refused at parse time)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def _integer(text):
    try:
        return int(text)
    except ValueError:
        pass
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not (math.isfinite(v) and v == int(v)):
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}")
    return int(v)


def _bounded(convert, ok, rule, name):
    """An argparse type: ``convert`` then require ``ok(value)``, else 'must be <rule>'."""
    def parse(text):
        v = convert(text)
        if not ok(v):
            raise argparse.ArgumentTypeError(f"must be {rule}, got {text!r}")
        return v
    parse.__name__ = name
    return parse


positive_float = _bounded(finite_float, lambda v: v > 0, "> 0", "positive_float")
nonneg_float = _bounded(finite_float, lambda v: v >= 0, ">= 0", "nonneg_float")
positive_int = _bounded(_integer, lambda v: v >= 1, "an integer >= 1", "positive_int")
nonneg_int = _bounded(_integer, lambda v: v >= 0, "an integer >= 0", "nonneg_int")


seed_int = _bounded(_integer, lambda v: 0 <= v <= SEED_MAX, "an integer in [0, 2^32 - 1] (a seed)", "seed_int")


def grid_spec(values):
    """``--grid LO HI N`` -> (lo, hi, n) with 0 < lo < hi and an integer N >= 2
    (:func:`nsmass.inference.pipeline.theta_grid`)."""
    from ..inference.pipeline import theta_grid

    return theta_grid(values, "--grid")


# --------------------------------------------------------------------------- output paths
def _first_existing(path):
    p = path.absolute()
    while not p.exists():
        p = p.parent
    return p


def _same_file(a, b):
    a, b = Path(a), Path(b)
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def check_output_file(path, flag="--out", inputs=()):
    """Refuse an output file path that cannot be written, before anything is computed:
    an existing directory, a path under a regular file, a folder without write access,
    or one of the command's own inputs (``inputs``: ``(flag, path)`` pairs, None skipped)
    -- writing would destroy what is being read."""
    if path is None:
        return None
    p = Path(path)
    for in_flag, in_path in inputs:
        if in_path is not None and _same_file(p, in_path):
            raise InputError(f"{flag} {path} is the command's input {in_flag} {in_path}: writing it would "
                             "overwrite the input; give another file name")
    if p.is_dir():
        raise InputError(f"{flag} {path} is a directory: give a file name")
    anchor = _first_existing(p.parent)
    if not anchor.is_dir():
        raise InputError(f"{flag} {path}: {anchor} is a file, not a folder")
    if not os.access(anchor, os.W_OK | os.X_OK):
        raise InputError(f"{flag} {path}: no write permission in {anchor}")
    return p


def check_distinct_frames(paths):
    """Refuse a frame given twice -- by name, through a link, or as a byte-identical copy:
    fitted as two epochs it would count the same photons twice (sigma / sqrt 2)."""
    import hashlib

    seen = {}
    for p in paths:
        p = Path(p)
        if not p.is_file():
            continue  # read_fits names the missing file
        h = hashlib.sha256(p.read_bytes()).hexdigest()
        if h in seen:
            how = "the same file" if _same_file(p, seen[h]) else "a byte-identical copy"
            raise InputError(f"{p} is {how} as {seen[h]}: a frame given twice would be fitted as two epochs and "
                             "count its photons twice; give each exposure once")
        seen[h] = p


def check_output_dir(path, flag="--out"):
    """The same for an output folder (created later if missing)."""
    if path is None:
        return None
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{flag} {path} is a file, not a folder")
    anchor = _first_existing(p)
    if not anchor.is_dir():
        raise InputError(f"{flag} {path}: {anchor} is a file, not a folder")
    if not os.access(anchor, os.W_OK | os.X_OK):
        raise InputError(f"{flag} {path}: no write permission in {anchor}")
    return p


# --------------------------------------------------------------------------- output
def print_json(obj):
    """Strict JSON on stdout: NaN and infinities become ``null``."""
    import json

    json.dump(json_safe(obj), sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")


def warn(command, message):
    print(f"nsmass {command}: WARNING: {message}", file=sys.stderr)


# --------------------------------------------------------------------------- flag groups
def add_sim_args(p, theta_required=True):
    p.add_argument("--theta-e", type=positive_float, required=theta_required,
                   default=None if theta_required else 0.005, help="true Einstein radius [arcsec]")
    p.add_argument("--lens-pix", type=finite_float, nargs=2, default=(2.5, -2.5), metavar=("X", "Y"),
                   help="lens offset from the central pixel [pixels] " + PAPER)
    p.add_argument("--photons", type=positive_float, default=3.5e6,
                   help="galaxy photons in the field [count] " + PAPER)
    p.add_argument("--sky-ratio", type=nonneg_float, default=12.5, help="sky / galaxy photons in the field " + PAPER)
    p.add_argument("--npix", type=positive_int, default=71, help="grid side [pixels] " + PAPER)
    p.add_argument("--pixscale", type=positive_float, default=0.004, help="pixel size [arcsec] " + PAPER)
    p.add_argument("--r-e", type=positive_float, default=1.0, help="de Vaucouleurs effective radius [arcsec] " + PAPER)
    p.add_argument("--r-c", type=nonneg_float, default=None,
                   help="core radius [arcsec] (default: 2 pixels = 0.008 arcsec, the paper's)")
    p.add_argument("--supersample", type=positive_int, default=None,
                   help="sub-pixels per axis when simulating (default: 1 without a PSF, 5 with a preset, the PSF "
                        "file's own sampling with --psf; a value a PSF file cannot take is refused)")
    p.add_argument("--profile", choices=("devauc_core", "sersic"), default="devauc_core",
                   help="source: the paper's cored de Vaucouleurs (eq. 10) or a general Sersic (default: %(default)s)")
    p.add_argument("--sersic-n", type=positive_float, default=4.0, help="Sersic index with --profile sersic")
    p.add_argument("--axis-ratio", type=positive_float, default=1.0, help="Sersic axis ratio q (0 < q <= 1)")


def sim_config(a):
    from ..model.pixels import PixelGrid
    from ..model.simulate import SimulationConfig, SourceProfile

    from ..model.pixels import validate_lens

    grid = PixelGrid(a.npix, a.npix, a.pixscale)
    if not getattr(a, "lens_off_frame", False):  # a lens off the frame is deliberate (one epoch of several)
        validate_lens(grid, a.lens_pix)
    r_c = 2 * a.pixscale if a.r_c is None else a.r_c
    return SimulationConfig(theta_e=a.theta_e, lens_pix=tuple(a.lens_pix), grid=grid,
                            source=SourceProfile(a.profile, r_e=a.r_e, r_c=r_c, n=a.sersic_n, q=a.axis_ratio),
                            photons=a.photons, sky_ratio=a.sky_ratio, supersample=a.supersample or 1,
                            lens_flux=getattr(a, "lens_flux", 0.0))


def add_sampler_args(p, seed_help="random seed, 0 to 2^32-1"):
    """Chains, warmup, draws and seed of a NUTS run (sample and compare)."""
    p.add_argument("--chains", type=positive_int, default=4, help="NUTS chains (default: %(default)s)")
    p.add_argument("--warmup", type=nonneg_int, default=1000, help="warmup steps per chain (default: %(default)s)")
    p.add_argument("--samples", type=positive_int, default=1000, help="draws per chain (default: %(default)s)")
    p.add_argument("--seed", type=seed_int, default=0, help=seed_help + " (default: %(default)s)")
    p.add_argument("--chain-method", choices=("sequential", "vectorized", "parallel"), default="sequential",
                   help="chains one after another, all in one vmapped program (a GPU's route), or one per device "
                        "(on CPU: one per core, made at start-up) (default: %(default)s)")


from ..model.shapelets import PAPER_NMAX  # noqa: E402  (the paper's n_max, one home)


def add_basis_args(p, method=True, prior=True, source=False):
    """The basis flags; ``source=True`` adds ``--source`` (auto: beta, n_max and an order-law
    prior chosen by the evidence; shapelets: the paper's flat-prior set) and its ranges."""
    if source:
        from ..inference.source import DECAY_BOUNDS, SOURCES

        p.add_argument("--source", choices=SOURCES, default="auto",
                       help="source model: auto = shapelets whose scale beta, order n_max and Gaussian prior "
                            "sigma_n = A (1+n)^-decay (n = n1+n2) are chosen by the evidence (reported on stderr "
                            "and in the JSON's 'source'); patch = auto plus a local patch of B-splines about the "
                            "lens with a Matern GP prior chosen by the evidence, theta_E from its posterior (one "
                            "frame; the JSON's 'patch'); pixels = a pixelated source plane (a Delaunay mesh of the "
                            "pixel centres, --mesh-stride) with a gradient or curvature regularisation whose strength "
                            "the evidence sets, theta_E from its evidence posterior (one frame; the JSON's 'pixels'); "
                            "shapelets = the paper's flat-prior set with --beta/--nmax (default: %(default)s)")
        from ..inference.pixel_source import STRENGTH_BOUNDS, STRIDE

        p.add_argument("--mesh-stride", type=positive_int, default=None,
                       help=f"--source pixels: image pixels per source-mesh vertex along each axis away from the lens "
                            f"(every pixel within 6 of it is one) (default: {STRIDE})")
        p.add_argument("--regularisation", choices=("auto", "gradient", "curvature"), default=None,
                       help="--source pixels: the prior's form, sum of squared differences over mesh edges "
                            "(gradient) or of each vertex from its neighbours' mean (curvature); auto: the one of "
                            "higher evidence (default: auto)")
        p.add_argument("--regularisation-range", type=positive_float, nargs=2, default=None, metavar=("LO", "HI"),
                       help="--source pixels: the evidence's search range of the regularisation strength, in units "
                            "of the data's weight per vertex (default: "
                            f"{STRENGTH_BOUNDS[0]:g} {STRENGTH_BOUNDS[1]:g})")
        p.add_argument("--beta-range", type=positive_float, nargs=2, default=None, metavar=("LO", "HI"),
                       help="--source auto: the evidence's search range of beta [arcsec] (default: one pixel to "
                            "half the field)")
        p.add_argument("--decay-range", type=finite_float, nargs=2, default=None, metavar=("LO", "HI"),
                       help=f"--source auto: the search range of the prior's decay with order (default: "
                            f"{DECAY_BOUNDS[0]:g} {DECAY_BOUNDS[1]:g})")
    p.add_argument("--beta", type=positive_float, default=None,
                   help="shapelet scale [arcsec] (default: Refregier rule sqrt(pixel*field) rounded to 1 "
                        "significant figure, 0.03 for the paper set-up" + ("; with --source auto: chosen by the "
                                                                           "evidence, held at this value if given)"
                                                                           if source else ")"))
    if source:
        p.add_argument("--nmax", type=nonneg_int, default=None,
                       help=f"maximum shapelet order (default: {PAPER_NMAX} per axis with --source shapelets, the "
                            "paper's; with --source auto chosen by the evidence, held at this value if given)")
        p.add_argument("--basis", choices=("square", "triangular"), default=None,
                       help="square: n1,n2 <= nmax (paper); triangular: n1+n2 <= nmax (default: square with "
                            "--source shapelets, triangular with --source auto)")
    else:
        p.add_argument("--nmax", type=nonneg_int, default=PAPER_NMAX, help="maximum shapelet order per axis " + PAPER)
        p.add_argument("--basis", choices=("square", "triangular"), default="square",
                       help="square: n1,n2 <= nmax (paper); triangular: n1+n2 <= nmax (default: %(default)s)")
    if method and source:
        p.add_argument("--method", choices=("auto", "fast", "direct"), default="auto",
                       help="likelihood path: far-field expansion (fast), dense design matrix (direct), or auto: fast "
                            "where it fits the memory budget and its exact near-lens disc is <= 25 %% of the pixels, "
                            "else direct, else whichever fits (the JSON's 'method' and 'method_reason' say which) "
                            "(default: %(default)s)")
    elif method:
        p.add_argument("--method", choices=("fast", "direct"), default="fast",
                       help="likelihood path: far-field expansion (fast) or dense design matrix (default: %(default)s)")
    if prior:
        from .vocabulary import alias

        p.add_argument("--coef-sigma", dest="prior_sigma", type=positive_float, default=None,
                       help="Gaussian prior sigma on every shapelet coefficient [count arcsec] (default: flat prior)")
        alias(p, "--prior-sigma", "--coef-sigma", new_dest="prior_sigma", type=positive_float)


def basis(a, grid):
    """The paper's flat-prior set from the flags (:func:`nsmass.inference.pipeline.paper_basis`)."""
    from ..inference.pipeline import paper_basis

    return paper_basis(a, grid)


# --------------------------------------------------------------------------- PSF
PSF_PRESETS = ("gaussian", "moffat", "airy", "tmt", "strehl")


def add_campaign_light_args(p):
    """A campaign's lens light: the photons simulated and whether the fit models them (mc, forecast)."""
    p.add_argument("--lens-flux", type=nonneg_float, default=0.0,
                   help="photons from the lens itself in the simulated images (default: %(default)s, a dark lens)")
    p.add_argument("--lens-light", choices=("none", "point"), default="none",
                   help="fit the lens's light as a point source (its flux marginalised) (default: %(default)s)")


def add_psf_args(p, presets=False):
    p.add_argument("--psf", default=None,
                   help="PSF FITS file (primary HDU or extension PSF; keyword PSFSCALE [arcsec], optional PSFTYPE "
                        "OPTICAL|EFFECTIVE) (default: the image's PSF extension, else no PSF)")
    if not presets:
        return
    p.add_argument("--psf-preset", choices=PSF_PRESETS, default=None,
                   help="analytic PSF instead of a file: gaussian/moffat (--psf-fwhm), airy (--psf-diameter, "
                        "--psf-wavelength, --psf-obscuration), tmt (the TMT segmented pupil by hcipy, "
                        "--psf-wavelength), strehl (airy core + Gaussian halo) (default: none)")
    for flag, kind, default, help_ in PRESET_FLAGS:
        p.add_argument(flag, type=kind, default=None, help=f"{help_} (default: {default:g})")


# flag, type, default, help -- each preset reads only its own (PRESET_USES): a flag no
# chosen preset reads is refused, never ignored
PRESET_FLAGS = (
    ("--psf-fwhm", positive_float, 0.01, "gaussian/moffat FWHM [arcsec]"),
    ("--psf-moffat-beta", positive_float, 3.0, "Moffat power index (> 1)"),
    ("--psf-diameter", positive_float, DIAMETER_M, "airy/strehl aperture diameter [m]"),
    ("--psf-wavelength", positive_float, BANDS_UM["J"], "airy/tmt/strehl wavelength [um] (J band)"),
    ("--psf-obscuration", nonneg_float, 0.0, "airy/strehl linear central obscuration [fraction of the diameter]"),
    ("--psf-strehl", positive_float, 0.5, "Strehl ratio of the strehl preset"),
    ("--psf-halo-fwhm", positive_float, 0.06, "halo FWHM of the strehl preset [arcsec]"),
    ("--psf-oversample", positive_int, 2, "any preset: the PSF written to the FITS file (for the fit) is sampled at "
                                          "pixscale / this"),
)
PRESET_USES = {
    "gaussian": ("psf_fwhm",), "moffat": ("psf_fwhm", "psf_moffat_beta"),
    "airy": ("psf_diameter", "psf_wavelength", "psf_obscuration"), "tmt": ("psf_wavelength",),
    "strehl": ("psf_diameter", "psf_wavelength", "psf_obscuration", "psf_strehl", "psf_halo_fwhm"),
}


def preset_values(a):
    """``{dest: value}`` of the preset flags with their defaults filled in; a flag given
    that the chosen preset (or no preset) does not read is refused."""
    kind = getattr(a, "psf_preset", None)
    uses = set(PRESET_USES.get(kind, ())) | ({"psf_oversample"} if kind else set())
    out = {}
    for flag, _, default, _ in PRESET_FLAGS:
        dest = flag[2:].replace("-", "_")
        v = getattr(a, dest, None)
        if v is not None and dest not in uses:
            raise InputError(f"{flag} describes an analytic PSF that is not drawn: " + (
                f"the {kind} preset does not read it" if kind else "give --psf-preset (" + ", ".join(
                    k for k, u in PRESET_USES.items() if dest in u or dest == "psf_oversample") + ")")
                + " or drop the flag")
        out[dest] = default if v is None else v
    return out


def psf_preset(a):
    """A callable ``scale [arcsec] -> PSF`` for the chosen preset, or None."""
    from ..model.psf import PSF

    kind = getattr(a, "psf_preset", None)
    v = preset_values(a) if hasattr(a, "psf_fwhm") else {}
    if kind is None:
        return None
    if kind == "gaussian":
        return lambda s: PSF.gaussian(v["psf_fwhm"], s)
    if kind == "moffat":
        return lambda s: PSF.moffat(v["psf_fwhm"], v["psf_moffat_beta"], s)
    airy = lambda s: PSF.airy(v["psf_diameter"], v["psf_wavelength"], s, v["psf_obscuration"])  # noqa: E731
    if kind == "airy":
        return airy
    if kind == "tmt":
        return lambda s: PSF.tmt(v["psf_wavelength"], s)
    return lambda s: PSF.strehl_mix(airy(s), v["psf_strehl"], v["psf_halo_fwhm"])


def psf_from_args(a, pixscale, data_psf=None):
    """The PSF the fit uses: ``--psf FILE``, else a preset at pixscale/--psf-oversample,
    else the image's own PSF extension, else None."""
    from ..observation.io import read_psf

    if getattr(a, "psf", None) and getattr(a, "psf_preset", None):
        raise InputError("give either --psf FILE or --psf-preset, not both")
    if getattr(a, "psf", None):
        return read_psf(a.psf, pixscale)
    preset = psf_preset(a)
    if preset is not None:
        return preset(pixscale / preset_values(a)["psf_oversample"])
    return data_psf


# --------------------------------------------------------------------------- lens position
def add_lens_position_args(p, what="lens offset from the central pixel [pixels]", parallax=True):
    """Where the lens is: ``--lens-pix X Y`` (once for every frame, or once per frame),
    ``--lens-radec RA DEC`` (with ``--pm-mas-yr``/``--pos-epoch`` for a moving lens) or
    ``--pulsar NAME`` (the ATNF catalogue: ``--psrcat DB``); one of them is required."""
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--lens-pix", type=finite_float, nargs=2, action="append", metavar=("X", "Y"),
                   help=what + "; repeat it once per frame for several frames (default: none)")
    g.add_argument("--lens-radec", nargs=2, metavar=("RA", "DEC"),
                   help="the lens's sky position instead (ICRS; sexagesimal 12:34:56.7 -01:02:03 or decimal degrees), "
                        "converted through each frame's celestial WCS (default: none)")
    g.add_argument("--pulsar", default=None, metavar="NAME",
                   help="the lens is this pulsar (J or B name): position, proper motion, parallax, their errors and "
                        "the DM distance from the ATNF catalogue (--psrcat), propagated to each frame's date "
                        "(default: none)")
    g.add_argument("--par", default=None, metavar="FILE",
                   help="the lens is the pulsar of this timing solution (.par, read with PINT): its position, "
                        "proper motion, parallax and their errors, propagated to each frame's date (default: none)")
    p.add_argument("--psrcat", default=None, metavar="DB",
                   help="a local psrcat.db for --pulsar (default: online through psrqpy)")
    p.add_argument("--pm-mas-yr", type=finite_float, nargs=2, default=None, metavar=("PMRA", "PMDEC"),
                   help="with --lens-radec: proper motion [mas/yr] (mu_alpha cos delta, mu_delta) (default: none, "
                        "the lens does not move)")
    p.add_argument("--pos-epoch", default=None,
                   help="with --pm-mas-yr: the epoch of --lens-radec (MJD, TDB, or an ISO date) (default: none)")
    if parallax:
        p.add_argument("--parallax-mas", type=finite_float, default=None,
                       help="with --pm-mas-yr: the lens's parallax [mas], for its annual displacement (default: none)")
    p.add_argument("--frame-tie-mas", type=nonneg_float, default=None,
                   help="radio-to-optical frame-tie error added to a catalogue position [mas] (default: 1, see "
                        "docs/conventions.md)")


def add_dm_model_arg(p, when="for a pulsar without a parallax"):
    """``--dm-model``: which DM distance a pulsar without a parallax gets (``nsmass.observation.ephemeris``)."""
    from ..observation.distance import NE2025_SIGMA_LN, YMW16_SIGMA_LN
    from ..observation.ephemeris import DM_MODELS

    p.add_argument("--dm-model", choices=DM_MODELS, default="auto",
                   help=f"{when}: the DM distance from NE2025 (through mwprop, log-normal sigma_ln = "
                        f"{NE2025_SIGMA_LN}) or the catalogue's YMW16 DIST_DM (sigma_ln = {YMW16_SIGMA_LN}); auto: "
                        "NE2025 where mwprop is installed, else YMW16 (widths measured against parallaxes, see "
                        "docs/conventions.md) (default: %(default)s)")


def lens_spec(a):
    """What ``frames_geometry`` takes from the lens flags: pixel offsets, a fixed
    ``SkyCoord`` or a :class:`~nsmass.observation.ephemeris.LensEphemeris`."""
    from ..observation.ephemeris import LensEphemeris, from_psrcat
    from .vocabulary import parse_epoch
    from ..observation.sky import parse_radec

    pm = getattr(a, "pm_mas_yr", None)
    px = getattr(a, "parallax_mas", None)
    if getattr(a, "par", None):
        from ..observation.ephemeris import from_par

        if pm is not None or a.pos_epoch is not None:
            raise InputError("--par takes the proper motion and its epoch from the timing solution: drop "
                             "--pm-mas-yr and --pos-epoch")
        eph = from_par(a.par)
        print(f"lens: {eph.label} from {eph.origin}: RA, Dec = {eph.ra_deg:.7f}, {eph.dec_deg:.7f} deg, proper "
              f"motion ({eph.pmra:g}, {eph.pmdec:g}) mas/yr" + (f", parallax {eph.parallax_mas:g} mas"
                                                               if eph.parallax_mas else ""), file=sys.stderr)
        return eph
    if getattr(a, "pulsar", None):
        if pm is not None or a.pos_epoch is not None:
            raise InputError("--pulsar takes the proper motion and its epoch from the catalogue: drop --pm-mas-yr "
                             "and --pos-epoch")
        eph = from_psrcat(a.pulsar, a.psrcat)
        print(f"lens: PSR {eph.name} from {eph.origin}: RA, Dec = {eph.ra_deg:.7f}, {eph.dec_deg:.7f} deg at MJD "
              f"{'?' if eph.ref_epoch is None else f'{eph.ref_epoch.mjd:.1f}'}, proper motion ({eph.pmra:g}, "
              f"{eph.pmdec:g}) mas/yr" + (f", parallax {eph.parallax_mas:g} mas" if eph.parallax_mas else ""),
              file=sys.stderr)
        return eph
    if a.psrcat is not None:
        raise InputError("--psrcat is the catalogue for --pulsar NAME")
    # scan's --parallax-mas only displaces a moving lens (sample's is also its distance prior,
    # read there with --parallax-err-mas): without a motion it would do nothing
    if px is not None and pm is None and not hasattr(a, "parallax_err_mas"):
        raise InputError("--parallax-mas displaces a moving lens annually: give it with --lens-radec, --pm-mas-yr "
                         "and --pos-epoch (a parallax alone changes nothing here)")
    if a.lens_radec is None:
        if pm is not None or a.pos_epoch is not None:
            raise InputError("--pm-mas-yr and --pos-epoch move a sky position: give --lens-radec (or --pulsar)")
        return [tuple(p) for p in a.lens_pix]
    coord = parse_radec(*a.lens_radec)
    if pm is None:  # (a parallax alone, without a proper motion, is a distance, not a motion)
        if a.pos_epoch is not None:
            raise InputError("--pos-epoch is the epoch of a moving lens: give --pm-mas-yr too")
        return coord
    if a.pos_epoch is None:
        raise InputError("a moving lens needs --pos-epoch, the epoch of --lens-radec")
    pmra, pmdec = pm
    return LensEphemeris(float(coord.ra.deg), float(coord.dec.deg), pmra=float(pmra), pmdec=float(pmdec),
                         ref_epoch=parse_epoch(a.pos_epoch, "--pos-epoch"), parallax_mas=px or None)


def lens_moves_with_frame(lens):
    """A lens placed from the sky (a position or an ephemeris) is placed through each
    frame's WCS, so a registration offset of the frame moves it too; a ``--lens-pix`` lens
    (``lens`` None) is where it was given in that frame's pixels."""
    from ..observation.ephemeris import LensEphemeris

    return lens is not None and (isinstance(lens, LensEphemeris) or hasattr(lens, "ra"))


def add_registration_arg(p, what):
    p.add_argument("--registration-err-mas", type=nonneg_float, default=0.0,
                   help=f"several frames: {what} each frame's registration offset relative to frame 1 (the galaxy, "
                        "and a lens placed from the sky, move with it), Gaussian prior sd [mas per axis]; 0 = the "
                        "WCSs/registration taken as exact (default: %(default)s)")


def lens_geometry(a, exposures, names, extra_err_mas=0.0):
    """Each frame's :class:`~nsmass.observation.epochs.FrameGeometry` from the lens flags (said on stderr)
    and the lens spec (an ephemeris carries the distance)."""
    from ..observation.epochs import frames_geometry

    lens = lens_spec(a)
    geo = frames_geometry(exposures, lens, names=names, frame_tie_mas=a.frame_tie_mas, extra_err_mas=extra_err_mas)
    if not isinstance(lens, list) or len(exposures) > 1:
        for name, g in zip(names, geo):
            err = "" if g.lens_err_mas is None else f" +- ({g.lens_err_mas[0]:.2g}, {g.lens_err_mas[1]:.2g}) mas"
            where = "" if g.lens_radec is None else f"RA, Dec = {g.lens_radec[0]:.7f}, {g.lens_radec[1]:.7f} deg{err}: "
            state = "" if g.on_frame else " -- off the frame: an unlensed image of the galaxy"
            print(f"{name}: lens at {where}({g.lens_pix[0]:.3f}, {g.lens_pix[1]:.3f}) pixels from the central pixel"
                  + state, file=sys.stderr)
    return geo, lens


def lens_offset(a, data, name="the image"):
    """One frame: ``(lens offset [pixels], (ra_deg, dec_deg) or None, FrameGeometry, lens spec)``."""
    geo, lens = lens_geometry(a, [data], [name])
    g = geo[0]  # (on the frame: frames_geometry refuses a lone frame without the lens)
    return g.lens_pix, g.lens_radec, g, lens
