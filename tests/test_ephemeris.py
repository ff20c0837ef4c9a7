"""The lens's astrometry from the ATNF catalogue and its distance prior (issue 10, point 2)."""

import argparse
import math

import pytest
from astropy.time import Time

from nsmass.ephemeris import FRAME_TIE_MAS, YMW16_SIGMA_LN, LensEphemeris, from_psrcat
from nsmass.errors import InputError


@pytest.fixture(scope="module")
def db(shared_dir):
    return shared_dir / "data" / "psrcat" / "psrcat-1.59.db"


def test_psrcat_entry_by_hand(db):
    """J0437-4715 in psrcat 1.59: RAJ 04:37:15.8961737 (+- 6e-7 s), DECJ -47:15:09.110714
    (+- 7e-6 arcsec), PM (121.4385, -71.4754) +- 0.002 mas/yr, PX 6.37 +- 0.09 mas at MJD 54500."""
    e = from_psrcat("J0437-4715", db)
    assert e.ra_deg == pytest.approx(15 * (4 + 37 / 60 + 15.8961737 / 3600), abs=1e-10)
    assert e.dec_deg == pytest.approx(-(47 + 15 / 60 + 9.110714 / 3600), abs=1e-10)
    cosd = math.cos(math.radians(e.dec_deg))
    assert e.ra_err_mas == pytest.approx(6e-7 * 15 * 1000 * cosd, rel=1e-9)  # seconds of time -> mas of alpha*
    assert e.dec_err_mas == pytest.approx(7e-3, rel=1e-9)
    assert (e.pmra, e.pmdec, e.parallax_mas, e.parallax_err_mas) == (121.4385, -71.4754, 6.37, 0.09)
    assert e.ref_epoch.mjd == 54500.0 and e.ref_epoch.scale == "tdb"
    # B names work too; the J name is what is recorded
    assert from_psrcat("B0950+08", db).name == "J0953+0755"
    with pytest.raises(InputError, match="not in the catalogue"):
        from_psrcat("J0437-4716", db)


def test_position_error_grows_with_the_time_from_the_position_epoch(db):
    """B0950+08: position +- (28.2, 80) mas at MJD 46375 and PM errors (0.08, 0.07) mas/yr:
    40 years later sigma = sqrt(sigma_pos^2 + (sigma_mu dt)^2 + tie^2)."""
    e = from_psrcat("B0950+08", db)
    t = Time(46375.0 + 40 * 365.25, format="mjd", scale="tdb")
    sx, sy = e.error_mas(t)
    assert sx == pytest.approx(math.sqrt(e.ra_err_mas**2 + (0.08 * 40) ** 2 + FRAME_TIE_MAS**2), rel=1e-6)
    assert sy == pytest.approx(math.sqrt(80.0**2 + (0.07 * 40) ** 2 + FRAME_TIE_MAS**2), rel=1e-6)
    assert e.error_mas(t, frame_tie_mas=0.0)[1] == pytest.approx(math.hypot(80.0, 2.8), rel=1e-6)


def test_distance_prior_parallax_then_dm_then_none(db):
    prior, why = from_psrcat("J0437-4715", db).distance_prior()
    assert (prior.kind, prior.value, prior.error) == ("parallax", 6.37, 0.09) and "parallax" in why
    # no parallax, a YMW16 DM distance of 1.78 kpc in the catalogue
    prior, why = from_psrcat("J0014+4746", db).distance_prior()
    assert (prior.kind, prior.value, prior.error) == ("lognormal", 1780.0, YMW16_SIGMA_LN) and "YMW16" in why
    assert from_psrcat("J0002+6216", db).distance_prior() is None


def test_sample_takes_the_distance_from_the_flags_first_then_the_pulsar(db):
    from nsmass.cli.bayes import _distance_prior

    ns = dict(parallax_mas=None, parallax_err_mas=None, distance_pc=None, distance_err_pc=None,
              distance_kind="gaussian")
    psr = from_psrcat("J0437-4715", db)
    prior, why = _distance_prior(argparse.Namespace(**ns), psr)
    assert prior.kind == "parallax" and "psrcat" in why
    flags = argparse.Namespace(**{**ns, "distance_pc": 200.0, "distance_err_pc": 20.0})
    prior, why = _distance_prior(flags, psr)
    assert (prior.kind, prior.value) == ("gaussian", 200.0) and why == "gaussian 200 +- 20 pc (command line)"
    with pytest.raises(InputError, match="neither a parallax nor a DM distance"):
        _distance_prior(argparse.Namespace(**ns), from_psrcat("J0002+6216", db))
    with pytest.raises(InputError, match="a distance prior is needed"):
        _distance_prior(argparse.Namespace(**ns), None)


def test_a_moving_lens_needs_its_epochs():
    with pytest.raises(InputError, match="epoch of its position"):
        LensEphemeris(150.0, 2.0, pmra=10.0)
    e = LensEphemeris(150.0, 2.0, pmra=10.0, ref_epoch=Time("2026-01-01", scale="utc"))
    with pytest.raises(InputError, match="observation date"):
        e.position(None)
    still = LensEphemeris(150.0, 2.0)
    assert still.position(None).ra.deg == 150.0 and still.error_mas(None) == (FRAME_TIE_MAS, FRAME_TIE_MAS)
