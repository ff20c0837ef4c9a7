"""The bad-input sweep of issue 29, point 7: each input that was silently overwritten,
silently wrong or a traceback is now one clear line (exit 2) or a warning.  Nearly every
case stops before any computation; the two that fit use a 21x21 image and n_max 4."""

import json
import shutil

import numpy as np
import pytest
from astropy.io import fits

from nsmass.cli import main
from nsmass.errors import InputError
from nsmass.observation.io import write_psf
from nsmass.model.psf import CENTRE_TOL_PIX, NEGATIVE_MAX, PSF

TINY = ["--npix", "21", "--photons", "2e6"]
LENS = ["--lens-pix", "2.5", "-2.5"]
SCAN = ["--source", "shapelets", "--method", "fast", "--nmax", "4", "--beta", "0.02", "--grid", "0.003", "0.009", "5"]


def fails(capsys, argv, *needles):
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, (argv, rc, err)
    assert "Traceback" not in err
    for n in needles:
        assert n in err, (n, err)
    return err


@pytest.fixture(scope="module")
def image(tmp_path_factory):
    path = tmp_path_factory.mktemp("inputs") / "sim.fits"
    assert main(["simulate", "--theta-e", "0.006", "--seed", "1", "--out", str(path)] + TINY) == 0
    return path


@pytest.fixture(scope="module")
def psf_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("psf") / "psf.fits"
    write_psf(path, PSF.gaussian(0.01, 0.002))
    return path


# ------------------------------------------------------------------ inputs silently overwritten
def test_an_output_that_is_an_input_is_refused(image, psf_file, tmp_path, capsys):
    before = psf_file.read_bytes()
    fails(capsys, ["simulate", "--theta-e", "0.006", "--psf", psf_file, "--out", psf_file] + TINY,
          "--out", "overwrite the input")
    assert psf_file.read_bytes() == before
    img = image.read_bytes()
    fails(capsys, ["scan", image, *LENS, *SCAN, "--plot", image], "--plot", "overwrite the input")
    # the same file under another name (a symbolic link) is the same file
    link = tmp_path / "link.fits"
    link.symlink_to(image)
    fails(capsys, ["scan", image, *LENS, *SCAN, "--plot", link], "overwrite the input")
    pytest.importorskip("photutils")
    fails(capsys, ["epsf", image, "--stars", "0", "0", "--out", image], "overwrite the input")
    assert image.read_bytes() == img


# ------------------------------------------------------------------ silently wrong
def test_a_frame_given_twice_is_refused(image, tmp_path, capsys):
    fails(capsys, ["scan", image, image, *LENS, *SCAN], "the same file", "twice")
    copy = tmp_path / "copy.fits"
    shutil.copy(image, copy)
    fails(capsys, ["scan", image, copy, *LENS, *SCAN], "byte-identical copy")
    fails(capsys, ["sample", image, copy, *LENS, "--distance-pc", "300", "--distance-err", "30pc", "--out",
                   tmp_path / "p.nc"], "byte-identical copy")


def test_psf_light_centroid_measured_and_refused_off_centre():
    g = PSF.gaussian(0.01, 0.002).kernel
    # moved by 2 kernel pixels along x: the centroid of a (wide enough) kernel moves by exactly that
    big = np.pad(g, 6)
    off = PSF(np.roll(big, 2, axis=1), 0.002)
    errors, _ = off.light_problems(0.004)
    assert len(errors) == 1 and "(+4.00, " in errors[0] and "1 image pixels" in errors[0]
    # just inside the rule: 0.08 image pixel = 0.16 kernel pixels, by a sub-cell shift of a smooth kernel
    x = (np.arange(big.shape[0]) - big.shape[0] // 2) * 0.002
    xx, yy = np.meshgrid(x, x)
    s = 0.01 / 2.3548
    shifted = np.exp(-((xx - 0.08 * 0.004) ** 2 + yy**2) / (2 * s * s))
    assert PSF(shifted, 0.002).light_problems(0.004) == ([], [])
    assert CENTRE_TOL_PIX == 0.1


def test_psf_file_off_centre_or_negative_is_refused_or_warned(image, tmp_path, capsys):
    g = np.pad(PSF.gaussian(0.01, 0.002).kernel, 8)
    off = tmp_path / "off.fits"
    write_psf(off, PSF(np.roll(g, 10, axis=1), 0.002))  # the issue's case: 0.02" off centre
    fails(capsys, ["scan", image, *LENS, *SCAN, "--psf", off], "light centroid", "recentre")
    neg = g.copy()
    neg[0, :] = -(NEGATIVE_MAX * 2) / neg.shape[1]  # a row of negative pixels holding 10 % of the light
    bad = tmp_path / "neg.fits"
    write_psf(bad, PSF(neg, 0.002))
    fails(capsys, ["scan", image, *LENS, *SCAN, "--psf", bad], "negative pixel", "clip it")
    small = g.copy()
    small[0, 0] = small[0, -1] = small[-1, 0] = small[-1, -1] = -0.005  # 2 % of the light, centred:
    # fitted with a warning (an ePSF's noisy wings hold ~0.1 %)
    mild = tmp_path / "mild.fits"
    write_psf(mild, PSF(small, 0.002))
    with pytest.warns(UserWarning, match="negative pixel"):
        from nsmass.observation.io import read_psf

        read_psf(mild, 0.004)
    # the simulator refuses any negative pixel: it renders light
    fails(capsys, ["simulate", "--theta-e", "0.006", "--psf", mild, "--out", tmp_path / "s.fits"] + TINY,
          "negative pixel", "not light")


def test_flags_that_would_be_ignored_are_refused(image, psf_file, tmp_path, capsys):
    out = tmp_path / "s.fits"
    fails(capsys, ["simulate", "--theta-e", "0.006", "--psf-fwhm", "0.02", "--out", out] + TINY,
          "--psf-fwhm", "--psf-preset")
    fails(capsys, ["simulate", "--theta-e", "0.006", "--psf-preset", "airy", "--psf-fwhm", "0.02", "--out", out]
          + TINY, "the airy preset does not read it")
    fails(capsys, ["simulate", "--theta-e", "0.006", "--psf", psf_file, "--supersample", "3", "--out", out] + TINY,
          "--supersample 3", "own sampling, 2")
    fails(capsys, ["scan", image, "--lens-radec", "10.0", "20.0", "--parallax-mas", "3", *SCAN],
          "--parallax-mas", "--pm-mas-yr")
    assert not out.exists()


def test_grid_task_list_over_memory_is_refused_before_any_file(tmp_path, capsys):
    spec = tmp_path / "g.toml"
    spec.write_text("realizations = 1e12\nchunk = 8\n[grid]\ntheta_e = [0.006]\n[image]\nnpix = 21\n")
    out = tmp_path / "out"
    fails(capsys, ["grid", spec, "--out", out, "--serial"], "task list", "realizations")
    assert not (out / "grid.json").exists()


# ------------------------------------------------------------------ borderline
def test_a_negative_lens_flux_is_warned(tmp_path, capsys):
    """A dip of 20000 photons at the lens (a PSF-shaped hole, through the image's own
    pixel response): the fitted lens light is negative by many sigma and is warned."""
    path = tmp_path / "hole.fits"
    assert main(["simulate", "--theta-e", "0.006", "--seed", "2", "--out", str(path)] + TINY) == 0
    with fits.open(path) as h:
        h = fits.HDUList([x.copy() for x in h])
    y, x = np.mgrid[:21, :21] - 10.0
    hole = np.exp(-((x - 2.5) ** 2 + (y + 2.5) ** 2) / (2 * 0.6**2))
    h["IMAGE"].data = h["IMAGE"].data - 2e4 * hole / hole.sum()
    h.writeto(path, overwrite=True)
    capsys.readouterr()
    assert main(["scan", str(path), *LENS, *SCAN, "--lens-light", "point", "--json"]) == 0
    cap = capsys.readouterr()
    best = json.loads(cap.out)["best"]
    assert best["lens_flux"] < -3 * best["lens_flux_err"]
    assert "lens's light comes out negative" in cap.err


def test_a_non_positive_parallax_falls_back_to_the_dm_with_a_warning():
    from astropy.time import Time

    from nsmass.observation.ephemeris import LensEphemeris

    e = LensEphemeris(10.0, 20.0, ref_epoch=Time(55000.0, format="mjd", scale="tdb"), parallax_mas=-0.5, parallax_err_mas=0.3, dm=10.0, dist_dm_kpc=1.2, name="J0000+0000")
    with pytest.warns(UserWarning, match="not positive"):
        prior, why = e.distance_prior("ymw16")
    assert prior.kind == "lognormal" and prior.value == pytest.approx(1200.0) and "YMW16" in why


def test_distance_names_a_negative_dm(tmp_path, capsys):
    from pathlib import Path

    db = tmp_path / "psrcat.db"
    mini = (Path(__file__).parent / "survey" / "data" / "mini_psrcat.db").read_text()
    db.write_text(mini + "PSRJ     J1400+1000                    test\nPSRB     B1357+10                      test\nRAJ      14:00:00.0   0.001   test\n"
                  "DECJ     +10:00:00.00    0.01    test\nDM       -5      0.1     test\n"
                  "PX       -0.4    0.2     test\nPOSEPOCH 51544.5                               test\n"
                  "@-----------------------------------------------------------------\n")
    assert main(["distance", "--pulsar", "J1400+1000", "--psrcat", str(db), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "not positive" in out["ne2025_note"] and "-5" in out["ne2025_note"]
    assert "not positive" in out["parallax_note"]


def test_a_position_a_galactic_wcs_cannot_project_is_named(tmp_path, capsys):
    path = tmp_path / "gal.fits"
    assert main(["simulate", "--theta-e", "0.006", "--seed", "1", "--out", str(path), "--radec", "10.0", "20.0"]
                + TINY) == 0
    with fits.open(path) as h:
        h = fits.HDUList([x.copy() for x in h])
    for x in h:
        if "CTYPE1" in x.header:  # the same numbers read as Galactic l, b: the ICRS position is far away
            x.header["CTYPE1"], x.header["CTYPE2"] = "GLON-TAN", "GLAT-TAN"
    h.writeto(path, overwrite=True)
    from astropy.coordinates import SkyCoord

    far = SkyCoord(l=10.0, b=20.0, unit="deg", frame="galactic").icrs  # the frame's centre, read as Galactic ...
    ra, dec = (far.ra.deg + 180.0) % 360.0, -far.dec.deg  # ... and its antipode: behind the tangent plane
    err = fails(capsys, ["scan", path, "--lens-radec", ra, dec, *SCAN], "cannot be projected", "180.0 deg")
    assert "nan" not in err


def test_epsf_from_one_star_is_warned(tmp_path, capsys):
    pytest.importorskip("photutils")
    y, x = np.mgrid[:41, :41] - 20.0
    img = 1e5 * np.exp(-(x**2 + y**2) / (2 * 1.2**2)) + np.random.default_rng(0).normal(0, 3, (41, 41))
    path = tmp_path / "one.fits"
    h = fits.PrimaryHDU(img)
    h.header["PIXSCALE"] = 0.004
    h.writeto(path)
    capsys.readouterr()
    assert main(["epsf", str(path), "--stars", "0", "0", "--size", "15", "--out", str(tmp_path / "e.fits")]) == 0
    assert "built from 1 star(s)" in capsys.readouterr().err


def test_rules_bias_check_against_hand_numbers():
    from nsmass.inference.rules import at_bracket_edge, bias_check, scatter

    best = np.array([1.0, 2.0, 3.0, 4.0])
    b = bias_check(best, 2.0)  # mean 2.5, sd 1.29099, se 0.645497
    assert b["bias"] == pytest.approx(0.5) and b["se"] == pytest.approx(0.6454972244)
    assert b["bias_se"] == pytest.approx(0.7745966692) and not b["biased"]
    assert bias_check(np.array([1.0, 1.01, 0.99, 1.0]), 0.9)["biased"]
    # numpy's linear percentiles of 1..4: 16th = 1.48, 84th = 3.52
    assert scatter(best) == pytest.approx(0.5 * (3.52 - 1.48))
    assert list(at_bracket_edge(np.array([0.0, 0.0009, 0.0011, 0.5, 0.9991]), 0.0, 1.0)) == [True, True, False,
                                                                                                False, True]
    with pytest.raises(InputError):
        PSF(np.ones((4, 4)), 0.002)
