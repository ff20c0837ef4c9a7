"""The lens's astrometry from the ATNF catalogue and its distance prior (issue 10, point 2)."""

import argparse
import math

import pytest
from astropy.time import Time

from nsmass.observation.ephemeris import FRAME_TIE_MAS, YMW16_SIGMA_LN, LensEphemeris, from_psrcat
from nsmass.errors import InputError


@pytest.fixture(scope="module")
def db(psrcat_subset):
    return psrcat_subset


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
    # no parallax, a YMW16 DM distance of 1.78 kpc in the catalogue (NE2025's is tested in test_distance)
    prior, why = from_psrcat("J0014+4746", db).distance_prior("ymw16")
    assert (prior.kind, prior.value, prior.error) == ("lognormal", 1780.0, YMW16_SIGMA_LN) and "YMW16" in why
    e = from_psrcat("J0002+6216", db)  # neither a parallax nor a DM in psrcat 1.59
    assert e.distance_prior() is None and "neither a parallax nor a DM" in e.no_distance_reason()
    with pytest.raises(InputError, match="DM model must be one of"):
        e.distance_prior("ne2001")


def test_sample_takes_the_distance_from_the_flags_first_then_the_pulsar(db):
    from nsmass.cli.bayes import _distance_prior

    import astropy.units as u

    ns = dict(parallax_mas=None, parallax_err_mas=None, distance_pc=None, distance_err=None,
              distance_kind="gaussian")
    psr = from_psrcat("J0437-4715", db)
    prior, why = _distance_prior(argparse.Namespace(**ns), psr)
    assert prior.kind == "parallax" and "psrcat" in why
    flags = argparse.Namespace(**{**ns, "distance_pc": 200.0, "distance_err": 20.0 * u.pc})
    prior, why = _distance_prior(flags, psr)
    assert (prior.kind, prior.value) == ("gaussian", 200.0) and why == "gaussian 200 +- 20 pc (command line)"
    with pytest.raises(InputError, match="neither a parallax nor a DM"):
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


J0437_PAR = """PSRJ           J0437-4715
RAJ            04:37:15.8961737  1  0.0000006
DECJ           -47:15:09.110714  1  0.000007
PMRA           121.4385          1  0.002
PMDEC          -71.4754          1  0.002
PX             6.37              1  0.09
POSEPOCH       54500
PEPOCH         54500
F0             173.6879458121843 1
DM             2.64476
UNITS          TDB
"""


def test_par_file_read_by_pint_equals_the_catalogue_and_pint_propagates_as_we_do(db, tmp_path):
    """A .par with psrcat's J0437-4715 numbers: PINT's reading = from_psrcat's, and PINT's own
    propagation to 2026 (coords_as_ICRS, proper motion only) = nsmass.observation.sky.propagate without
    the parallax, to 1 uas."""
    from dataclasses import replace

    from pint.models import get_model

    par = tmp_path / "j0437.par"
    par.write_text(J0437_PAR)
    from nsmass.observation.ephemeris import from_par

    e, c = from_par(par), from_psrcat("J0437-4715", db)
    for k in ("ra_deg", "dec_deg", "pmra", "pmdec", "parallax_mas", "parallax_err_mas", "pmra_err", "dm"):
        assert getattr(e, k) == pytest.approx(getattr(c, k), rel=1e-12), k
    assert e.ra_err_mas == pytest.approx(c.ra_err_mas, rel=1e-9) and e.ref_epoch.mjd == 54500.0
    assert e.distance_prior()[0].value == 6.37 and "PINT" in e.origin
    t = Time("2026-01-10T00:00:00", scale="utc")
    ours = replace(e, parallax_mas=None).position(t)
    pint_c = get_model(str(par)).coords_as_ICRS(epoch=t.tdb.mjd)
    assert ours.separation(pint_c).to_value("uas") < 1.0
    # the parallax displacement is on top: up to ~6 mas at 157 pc
    assert 0.1 < e.position(t).separation(ours).to_value("mas") < 6.4


def test_par_file_without_a_position_is_refused(tmp_path):
    from nsmass.observation.ephemeris import from_par

    bad = tmp_path / "nopos.par"
    bad.write_text("PSRJ J0000+0000\nF0 1.0 1\nPEPOCH 54500\n")
    with pytest.raises(InputError, match="has no position"):
        from_par(bad)
    with pytest.raises(InputError, match="no such timing solution"):
        from_par(tmp_path / "missing.par")
