"""Cross-match: separations vs hand-computed spherical trigonometry, propagation vs
astropy, closest approach of a synthetic track, the paper's Tables 2-3, psrcat 1.59."""

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import SkyCoord
from astropy.table import Table
from astropy.time import Time

from nsmass.errors import InputError
from nsmass.survey.crossmatch import closest_approach, find_pairs, propagate
from nsmass.survey.galaxies import read_galaxies, sdss_galaxy_sql, vizier_2mass_xsc_query
from nsmass.survey.paper import check_paper_pairs
from nsmass.survey.pulsars import load_pulsars


def haversine_arcsec(ra1, dec1, ra2, dec2):
    r1, d1, r2, d2 = np.radians([ra1, dec1, ra2, dec2])
    a = np.sin((d2 - d1) / 2) ** 2 + np.cos(d1) * np.cos(d2) * np.sin((r2 - r1) / 2) ** 2
    return np.degrees(2 * np.arcsin(np.sqrt(a))) * 3600


def hms(h, m, s):
    return 15 * (h + m / 60 + s / 3600)


def dms(sign, d, m, s):
    return sign * (d + m / 60 + s / 3600)


def test_paper_separations_vs_spherical_trigonometry():
    t = check_paper_pairs()
    # J1238+21: 12:38:23.177 +21:52:11.075 vs 12:38:23.203 +21:52:11.258
    ref = haversine_arcsec(hms(12, 38, 23.177), dms(1, 21, 52, 11.075), hms(12, 38, 23.203), dms(1, 21, 52, 11.258))
    row = t[t["pulsar"] == "J1238+21"][0]
    assert row["sep_computed"] == pytest.approx(ref, rel=1e-9)
    assert list(t["ok"]) == [False, False, True, True, True]  # B1900-06 and J0927+23 do not match their listing
    assert t[t["pulsar"] == "B1900-06"][0]["sep_computed"] == pytest.approx(12.84, abs=0.01)


def _pulsars(rows):
    t = Table(rows=rows, names=["name", "ra", "dec", "pmra", "pmdec", "posepoch", "dist", "assoc"])
    t["has_pm"] = np.isfinite(t["pmra"]) & np.isfinite(t["pmdec"])
    t["in_gc"] = ["GC" in a for a in t["assoc"]]
    return t


def test_propagation_is_proper_motion_times_time():
    """Against the analytic small-displacement answer (not astropy against itself): after
    T = 40 yr at (mu_a*, mu_d) = (120, -80) mas/yr the pulsar has moved mu T = 5.77" along
    position angle atan2(mu_a*, mu_d) east of north, and dDec = mu_d T, dRA cos(Dec) = mu_a* T."""
    p = _pulsars([("A", 150.0, 30.0, 120.0, -80.0, 55000.0, 1.0, "")])
    epoch = Time(55000 + 365.25 * 40, format="mjd")
    got = propagate(p, epoch)[0]
    start = SkyCoord(150 * u.deg, 30 * u.deg)
    assert start.separation(got).to_value(u.arcsec) == pytest.approx(np.hypot(120, 80) * 40 / 1e3, rel=1e-4)
    assert start.position_angle(got).to_value(u.rad) == pytest.approx(np.arctan2(120, -80), abs=1e-4)
    assert (got.dec.deg - 30.0) * 3600 == pytest.approx(-80 * 40 / 1e3, rel=1e-3)
    assert (got.ra.deg - 150.0) * 3600 * np.cos(np.radians(30.0)) == pytest.approx(120 * 40 / 1e3, rel=1e-3)


def test_closest_approach_synthetic_track():
    # start 10" west, 2" north, moving east at 0.5"/yr: closest at t = 20 yr, distance 2"
    t, d = closest_approach(-10.0, 2.0, 0.5, 0.0, 100.0)
    assert (float(t), float(d)) == pytest.approx((20.0, 2.0))
    t, d = closest_approach(-10.0, 2.0, 0.5, 0.0, 10.0)  # horizon first
    assert float(t) == 10.0 and float(d) == pytest.approx(np.hypot(5, 2))
    t, d = closest_approach(10.0, 0.0, 0.5, 0.0, 100.0)  # moving away: now is closest
    assert float(t) == 0.0 and float(d) == 10.0


def test_find_pairs_existing_and_promising():
    dec0 = 10.0
    g = Table({"name": ["g1", "g2"], "ra": [200.0, 201.0], "dec": [dec0, dec0]})
    # p1 1" from g1 now; p2 20" east of g2 moving west at 500 mas/yr -> crosses in 40 yr
    off = 20.0 / 3600 / np.cos(np.radians(dec0))
    p = _pulsars([("p1", 200.0 + 1 / 3600 / np.cos(np.radians(dec0)), dec0, np.nan, np.nan, 51544.5, 1.0, ""),
                  ("p2", 201.0 + off, dec0, -500.0, 0.0, 51544.5, 1.0, "GC"),
                  ("p3", 100.0, -20.0, 10.0, 10.0, 51544.5, 1.0, "")])
    res = find_pairs(p, g, radius=3 * u.arcsec, horizon=100 * u.yr, epoch=Time("J2000"))
    assert list(res["pulsar"]) == ["p2", "p1"]
    r1 = res[res["pulsar"] == "p1"][0]
    assert r1["status"] == "existing" and r1["sep_now"] == pytest.approx(1.0, abs=1e-6) and not r1["has_pm"]
    r2 = res[res["pulsar"] == "p2"][0]
    assert r2["status"] == "promising" and r2["t_closest"] == pytest.approx(40.0, rel=1e-3) and r2["in_gc"]


def test_galaxy_catalogue_errors(tmp_path):
    path = tmp_path / "g.csv"
    Table({"RA": [10.0], "DEC": [95.0]}).write(path)
    with pytest.raises(InputError, match="no column"):
        read_galaxies(path)
    with pytest.raises(InputError, match="out of range"):
        read_galaxies(path, ra="RA", dec="DEC")
    q = vizier_2mass_xsc_query(150.0, 2.0, 30.0)
    assert q["catalog"] == "VII/233/xsc" and q["radius_arcsec"] == 30.0 and "Jmag" in q["columns"]
    with pytest.raises(InputError):
        vizier_2mass_xsc_query(400.0, 2.0, 30.0)
    sql = sdss_galaxy_sql(189.5966, 21.8698, 3.0)
    assert "fGetNearbyObjEq(189.5966000, 21.8698000, 0.050000)" in sql and "p.type = 3" in sql


def test_psrcat_159(shared_dir):
    db = shared_dir / "data" / "psrcat" / "psrcat-1.59.db"
    if not db.exists():
        pytest.skip(f"{db} absent")
    p = load_pulsars(db)
    assert len(p) == 2659  # shared/README: 2,659 pulsars
    assert int(p["has_pm"].sum()) == 344
    j2317 = p[p["name"] == "J2317+1439"][0]
    assert j2317["ra"] == pytest.approx(hms(23, 17, 9.2355), abs=1e-5)
    assert p["in_gc"].sum() > 100


def test_unparseable_psrcat(tmp_path):
    bad = tmp_path / "bad.db"
    bad.write_text("this is not a psrcat database\n")
    with pytest.raises(InputError, match="psrcat"):
        load_pulsars(bad)


def test_service_table_to_nsmass_columns():
    """The mapping used by the 2MASS/SDSS helpers, on a table shaped like VizieR's answer."""
    from nsmass.survey.galaxies import _standard_table

    t = Table({"2MASX": ["J19033714-0632191"], "RAJ2000": [285.9048], "DEJ2000": [-6.5386], "Jmag": [13.161],
               "r.ext": [7.5]})
    out = _standard_table(t, "2MASX", "RAJ2000", "DEJ2000", "Jmag", "r.ext")
    assert out["name"][0] == "J19033714-0632191" and out["mag"][0] == 13.161
    assert out["ra"].unit == u.deg and out["size"].quantity[0] == 7.5 * u.arcsec
