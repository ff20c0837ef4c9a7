"""``epsf``: an effective PSF from the stars of the user's own frame (photutils), written
as a PSF file that every ``--psf`` flag reads."""

import json

import numpy as np

from ..errors import InputError
from .options import check_output_file, finite_float, positive_float, positive_int, warn

MIN_STARS = 3  # an ePSF from fewer stars is warned


def cmd_epsf(a):
    from ..observation.epsf import build_epsf, find_stars
    from ..observation.io import read_frame, write_psf

    check_output_file(a.out, inputs=[("frame", a.frame)])
    check_output_file(a.plot, "--plot", inputs=[("frame", a.frame), ("--out", a.out)])
    if a.size % 2 == 0 or a.size < 5:
        raise InputError(f"--size must be an odd number of pixels >= 5, got {a.size}")
    image, pixscale, mask = read_frame(a.frame, a.pixscale)
    if a.stars:
        if len(a.stars) % 2:
            raise InputError(f"--stars takes x y pairs (pixels from the central pixel), got {len(a.stars)} numbers")
        pos = np.asarray(a.stars, float).reshape(-1, 2)
    else:
        pos = find_stars(image, a.find, fwhm_pix=a.fwhm_pix, threshold_sigma=a.threshold, size=a.size, mask=mask)
    psf, info = build_epsf(image, pos, pixscale=pixscale, size=a.size, oversampling=a.oversample, mask=mask)
    write_psf(a.out, psf, {"NSTARS": (info["n_stars"], "stars in the ePSF"),
                           "OVERSAMP": (info["oversampling"], "ePSF grid per pixel while building")})
    fwhm = psf.fwhm()
    if info["n_stars"] < MIN_STARS:
        warn("epsf", f"the ePSF is built from {info['n_stars']} star(s): it carries their noise, and nothing checks "
                     "that they are point sources (a galaxy core or a blend would be taken for the PSF); use at least "
                     f"{MIN_STARS} isolated stars and compare their profiles (--plot)")
    print(f"wrote {a.out}: effective PSF {psf.size}x{psf.size} at {pixscale:g}\"/pixel from {info['n_stars']} "
          f"stars (photutils EPSFBuilder, oversampling {info['oversampling']}); FWHM {fwhm * 1e3:.2f} mas "
          f"({fwhm / pixscale:.2f} pixels)")
    if a.plot:
        from ..plots import plot_psf

        plot_psf(psf, a.plot, title=f"ePSF from {info['n_stars']} stars")
    if a.json:
        print(json.dumps({"psf": str(a.out), "n_stars": info["n_stars"], "fwhm_arcsec": fwhm, "pixscale": pixscale,
                          "stars_pix": info["fitted_positions_pix"]}))


def add_parsers(sub, fmt):
    s = sub.add_parser("epsf", formatter_class=fmt,
                       help="an effective PSF from the stars of a frame (photutils EPSFBuilder) for --psf",
                       description="Build an effective PSF -- the optical PSF convolved with the pixel response,\n"
                                   "sampled at the detector's pixels (PSFTYPE = EFFECTIVE, PSFSCALE = PIXSCALE) --\n"
                                   "from stars in the user's own frame, with photutils' EPSFBuilder (Anderson & King\n"
                                   "2000). Give the stars (--stars) or let DAOStarFinder pick the brightest isolated\n"
                                   "ones (--find). The result is read by --psf in simulate, scan, mc, beta, sample and\n"
                                   "forecast.")
    s.add_argument("frame", help="FITS frame with stars (extension IMAGE if present, else the primary HDU)")
    s.add_argument("--out", required=True, help="output PSF FITS file (read by --psf)")
    s.add_argument("--stars", type=finite_float, nargs="+", metavar="X Y",
                   help="star positions, x y pairs [pixels from the central pixel] (default: found with --find)")
    s.add_argument("--find", type=positive_int, default=20,
                   help="without --stars: use the N brightest isolated stars (default: %(default)s)")
    s.add_argument("--fwhm-pix", type=positive_float, default=2.0,
                   help="star FWHM guess for the finder [pixels] (default: %(default)s)")
    s.add_argument("--threshold", type=positive_float, default=5.0,
                   help="finder threshold [sigma of the sky] (default: %(default)s)")
    s.add_argument("--size", type=positive_int, default=15,
                   help="cutout and PSF size [pixels, odd] (default: %(default)s)")
    s.add_argument("--oversample", type=positive_int, default=2,
                   help="ePSF grid per pixel while building (2 recovers a Gaussian core's width to ~0.1 %% with "
                        "30 stars; default: %(default)s)")
    s.add_argument("--pixscale", type=positive_float, default=None,
                   help="arcsec per pixel, for frames without PIXSCALE (default: the header's)")
    s.add_argument("--plot", default=None, help="PNG of the ePSF and its profiles (default: none)")
    s.add_argument("--json", action="store_true", help="also print a JSON summary")
    s.set_defaults(func=cmd_epsf)
