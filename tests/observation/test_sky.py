"""Sky coordinates of a frame (``nsmass.observation.sky``, ``read_fits``, ``--lens-radec``): offsets
against a gnomonic projection written out by hand, the WCS and epoch through the FITS
layout, and every malformed input refused with a message."""

import json
import math

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import SkyCoord
from astropy.io import fits
from astropy.time import Time
from astropy.wcs import WCS

from nsmass.cli import main
from nsmass.errors import InputError
from nsmass.observation.io import read_fits, write_fits
from nsmass.observation.sky import (frame_epoch, frame_wcs, offset_to_radec, parse_radec, radec_to_offset, simple_wcs,
                        wcs_pixscale, wcs_rotation)

RA0, DEC0 = 201.365, -43.019  # deg: a southern field, where cos(Dec) matters
SHAPE = (25, 31)  # (ny, nx): not square, so rows and columns cannot be swapped unnoticed


def _rotated_nonsquare_wcs():
    """TAN at (RA0, DEC0) on the central pixel, 3.9 x 4.3 mas pixels rotated by 23 deg."""
    w = WCS(naxis=2)
    w.wcs.ctype = ["RA---TAN", "DEC--TAN"]
    ny, nx = SHAPE
    w.wcs.crpix = [(nx + 1) / 2, (ny + 1) / 2]
    w.wcs.crval = [RA0, DEC0]
    t = math.radians(23.0)
    sx, sy = 0.0039 / 3600, 0.0043 / 3600
    w.wcs.cd = np.array([[-sx * math.cos(t), sy * math.sin(t)], [sx * math.sin(t), sy * math.cos(t)]])
    return w


def _hand_offset(cd_deg, ra, dec):
    """Pixel offset from the reference pixel by the gnomonic projection's formulas
    (Calabretta & Greisen 2002, TAN): standard coordinates (xi, eta) about (RA0, DEC0)
    in degrees, then the inverse CD matrix."""
    a0, d0, a, d = (math.radians(v) for v in (RA0, DEC0, ra, dec))
    cosc = math.sin(d0) * math.sin(d) + math.cos(d0) * math.cos(d) * math.cos(a - a0)
    xi = math.cos(d) * math.sin(a - a0) / cosc
    eta = (math.cos(d0) * math.sin(d) - math.sin(d0) * math.cos(d) * math.cos(a - a0)) / cosc
    return np.linalg.solve(cd_deg, np.degrees([xi, eta]))


def test_offsets_match_a_hand_written_gnomonic_projection():
    w = _rotated_nonsquare_wcs()
    rng = np.random.default_rng(4)
    for _ in range(6):  # points anywhere within ~0.1" of the reference
        ra = RA0 + rng.uniform(-1, 1) * 0.05 / 3600 / math.cos(math.radians(DEC0))
        dec = DEC0 + rng.uniform(-1, 1) * 0.05 / 3600
        got = radec_to_offset(w, SHAPE, SkyCoord(ra * u.deg, dec * u.deg))
        want = _hand_offset(w.wcs.cd, ra, dec)
        np.testing.assert_allclose(got, want, atol=1e-6)  # pixels
        back = offset_to_radec(w, SHAPE, *got)
        assert back.separation(SkyCoord(ra * u.deg, dec * u.deg)).arcsec < 1e-9
    # the two pixel scales are the CD columns' norms; the fit refuses non-square pixels
    sx, sy = wcs_pixscale(w, "test", square=False)
    assert (sx, sy) == pytest.approx((0.0039, 0.0043), rel=1e-9)
    with pytest.raises(InputError, match="not square"):
        wcs_pixscale(w, "test")


def test_simple_wcs_puts_the_y_axis_at_its_position_angle_and_east_left():
    w = simple_wcs(SHAPE, 0.004, RA0, DEC0, pa_deg=35.0)
    centre = offset_to_radec(w, SHAPE, 0.0, 0.0)
    assert centre.separation(SkyCoord(RA0 * u.deg, DEC0 * u.deg)).arcsec < 1e-9  # the central pixel
    up = offset_to_radec(w, SHAPE, 0.0, 10.0)
    assert centre.position_angle(up).deg == pytest.approx(35.0, abs=1e-6)
    assert centre.separation(up).arcsec == pytest.approx(0.04, rel=1e-8)
    left = offset_to_radec(simple_wcs(SHAPE, 0.004, RA0, DEC0), SHAPE, -10.0, 0.0)
    assert centre.position_angle(left).deg == pytest.approx(90.0, abs=1e-6)  # -x is east at pa = 0
    assert wcs_rotation(w) == (pytest.approx(35.0), False)


def test_the_fits_layout_carries_the_wcs_and_the_epoch(tmp_path):
    img = np.random.default_rng(0).normal(0, 1, (SHAPE))
    w = simple_wcs(SHAPE, 0.004, RA0, DEC0, pa_deg=-12.0)
    t = Time("2026-05-04T03:00:00", scale="utc")
    path = tmp_path / "f.fits"
    write_fits(path, img, np.ones(SHAPE), 0.004, wcs=w, epoch=t)
    ex = read_fits(path)
    assert ex.wcs is not None and ex.pixscale == pytest.approx(0.004)
    assert abs((ex.epoch - t).to_value(u.s)) < 1e-3
    c = SkyCoord((RA0 + 1e-6) * u.deg, (DEC0 - 2e-6) * u.deg)
    np.testing.assert_allclose(ex.lens_offset(c), radec_to_offset(w, SHAPE, c), atol=1e-9)
    # no PIXSCALE keyword: the scale comes from the WCS
    with fits.open(path) as h:
        for hdu in h:
            hdu.header.pop("PIXSCALE", None)
        h.writeto(tmp_path / "nops.fits")
    assert read_fits(tmp_path / "nops.fits").pixscale == pytest.approx(0.004, rel=1e-9)


def _edited(path, out, edit):
    with fits.open(path) as h:
        edit(h)
        h.writeto(out)
    return out


@pytest.mark.parametrize("edit, needle", [
    # (PIXSCALE in both headers, where nsmass writes it: in IMAGE alone it disagrees with the primary's first)
    (lambda h: (h["IMAGE"].header.update(PIXSCALE=0.005), h[0].header.update(PIXSCALE=0.005)), "disagrees with the WCS"),
    (lambda h: h["IMAGE"].header.update(CTYPE1="XPOS", CTYPE2="YPOS", CUNIT1="m", CUNIT2="m"), "not celestial"),
    (lambda h: h[0].header.update({"DATE-OBS": "last tuesday"}), "not an ISO date"),
    (lambda h: h[0].header.update({"MJD-OBS": "soon"}), "MJD-OBS"),
])
def test_bad_sky_keywords_are_refused(tmp_path, edit, needle):
    path = tmp_path / "f.fits"
    write_fits(path, np.ones(SHAPE), np.ones(SHAPE), 0.004, wcs=simple_wcs(SHAPE, 0.004, RA0, DEC0),
               epoch=Time("2026-05-04", scale="utc"))
    with pytest.raises(InputError, match=needle):
        read_fits(_edited(path, tmp_path / "bad.fits", edit))


def test_headers_without_a_wcs_or_a_date_give_none():
    h = fits.Header({"PIXSCALE": 0.004})
    assert frame_wcs(h, "x") is None and frame_epoch(h, "x") is None


@pytest.mark.parametrize("ra, dec, want", [
    ("13:25:27.6", "-43:01:08.8", (201.365, -43.019111)),
    ("13h25m27.6s", "-43d01m08.8s", (201.365, -43.019111)),
    ("201.365", "-43.019", (201.365, -43.019)),
])
def test_radec_forms(ra, dec, want):
    c = parse_radec(ra, dec)
    assert (c.ra.deg, c.dec.deg) == pytest.approx(want, abs=1e-6)


def test_unreadable_radec_is_refused():
    with pytest.raises(InputError, match="cannot read the sky position"):
        parse_radec("13:25", "north")


SIM = ["simulate", "--theta-e", "0.006", "--lens-pix", "2.5", "-2.5", "--npix", "21", "--photons", "1e6",
       "--seed", "2"]
FIT = ["--grid", "0.003", "0.009", "5", "--nmax", "4", "--beta", "0.015", "--json", "--no-progress"]


def test_scan_with_the_lens_radec_is_the_scan_at_its_pixels(tmp_path, capsys):
    """A frame rotated by 35 deg: the sky position that ``--lens-pix`` reports, given back as
    ``--lens-radec``, lands on the same offset and the same fit."""
    path = tmp_path / "w.fits"
    assert main(SIM + ["--radec", "13:25:27.6", "-43:01:08.8", "--pa-deg", "35", "--date-obs", "2026-05-04",
                       "--out", str(path)]) == 0
    capsys.readouterr()
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(path), "--lens-pix", "2.5", "-2.5"] + FIT) == 0
    by_pix = json.loads(capsys.readouterr().out)
    ra, dec = by_pix["lens_radec"]
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(path), "--lens-radec", repr(ra), repr(dec)] + FIT) == 0
    cap = capsys.readouterr()
    by_sky = json.loads(cap.out)
    assert "pixels from the central pixel" in cap.err
    np.testing.assert_allclose(by_sky["lens_pix"], [2.5, -2.5], atol=1e-6)
    assert by_sky["best"]["theta_e"] == pytest.approx(by_pix["best"]["theta_e"], rel=1e-6)
    # outside the frame, and a frame without a WCS: exit 2 with the reason
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(path), "--lens-radec", f"{ra + 0.01:.6f}", f"{dec:.6f}"] + FIT) == 2
    assert "outside the 21x21 field" in capsys.readouterr().err
    plain = tmp_path / "plain.fits"
    assert main(SIM + ["--out", str(plain)]) == 0
    capsys.readouterr()
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(plain), "--lens-radec", f"{ra:.6f}", f"{dec:.6f}"] + FIT) == 2
    assert "needs a celestial WCS" in capsys.readouterr().err
    assert main(["sample", str(plain), "--lens-radec", f"{ra:.6f}", f"{dec:.6f}", "--lens-err", "1mas",
                 "--distance-pc", "160", "--distance-err", "16pc", "--out", str(tmp_path / "p.nc")]) == 2
    assert "needs a celestial WCS" in capsys.readouterr().err
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(plain), "--lens-pix", "2.5", "-2.5", "--lens-radec", "1", "2"] + FIT) == 2


def test_date_obs_and_mjd_obs_must_agree(tmp_path):
    h = fits.Header({"DATE-OBS": "2026-05-04T03:00:00", "MJD-OBS": 61164.125})
    assert frame_epoch(h, "x").isot == "2026-05-04T03:00:00.000"
    h["MJD-OBS"] = 61200.0
    with pytest.raises(InputError, match="more than a day apart"):
        frame_epoch(h, "x")


def test_proper_motion_and_parallax_against_the_textbook_formulae():
    """``propagate``: 5 years of proper motion against the linear tangent-plane motion
    (second-order terms < 1 uas here), and the annual parallax displacement against the
    parallax factors (Green, Spherical Astronomy 1985, eq. 11.19): Delta alpha cos delta =
    pi (X sin a - Y cos a), Delta delta = pi (X cos a sin d + Y sin a sin d - Z cos d), with
    the Earth's barycentric position (X, Y, Z) [au] at the epoch."""
    from astropy.coordinates import get_body_barycentric

    from nsmass.observation.sky import propagate

    t0, t1 = Time(55000.0, format="mjd", scale="tdb"), Time("2026-05-04T03:00:00", scale="utc")
    years = (t1.tdb - t0).to_value(u.yr)
    ref = SkyCoord(RA0 * u.deg, DEC0 * u.deg)
    moved = propagate(RA0, DEC0, 50.0, -80.0, t0, t1)
    dra, ddec = ref.spherical_offsets_to(moved)
    np.testing.assert_allclose([dra.to_value(u.mas), ddec.to_value(u.mas)], [50.0 * years, -80.0 * years], atol=1e-3)
    # parallax 5 mas (200 pc), no proper motion: the displacement from the distant direction
    seen = propagate(RA0, DEC0, 0.0, 0.0, t0, t1, parallax_mas=5.0)
    dra, ddec = propagate(RA0, DEC0, 0.0, 0.0, t0, t1).spherical_offsets_to(seen)
    X, Y, Z = get_body_barycentric("earth", t1).xyz.to_value(u.au)
    a, d = math.radians(RA0), math.radians(DEC0)
    want = 5.0 * np.array([X * math.sin(a) - Y * math.cos(a),
                           X * math.cos(a) * math.sin(d) + Y * math.sin(a) * math.sin(d) - Z * math.cos(d)])
    np.testing.assert_allclose([dra.to_value(u.mas), ddec.to_value(u.mas)], want, atol=1e-4)
    assert np.hypot(*want) > 2.0  # the displacement is a real one at this epoch
    with pytest.raises(InputError, match="parallax"):
        propagate(RA0, DEC0, 0.0, 0.0, t0, t1, parallax_mas=-1.0)
