"""The survey commands on a small psrcat fixture of our own (tests/survey/data)."""

import json
from pathlib import Path

import numpy as np
import pytest
from astropy.table import Table

from nsmass.cli import main

DATA = Path(__file__).parent / "data"


def test_pairs_command(tmp_path, capsys):
    gal = tmp_path / "gal.csv"
    Table({"RA": [200.0, 202.5, 10.0], "DEC": [10.0, 10.0, -5.0], "ID": ["g1", "g2", "g3"],
           "J": [19.5, 20.0, 18.0]}).write(gal)
    out = tmp_path / "pairs.ecsv"
    assert main(["pairs", "--galaxies", str(gal), "--psrcat", str(DATA / "mini_psrcat.db"), "--ra-col", "RA",
                 "--dec-col", "DEC", "--name-col", "ID", "--mag-col", "J", "--out", str(out)]) == 0
    t = Table.read(out, format="ascii.ecsv")
    rows = {r["galaxy"]: r for r in t}
    assert set(rows) == {"g1", "g2"}
    assert rows["g2"]["status"] == "existing" and rows["g2"]["in_gc"] and rows["g2"]["sep_now"] == pytest.approx(1.0, abs=0.01)
    # 20" east, moving west at 0.5"/yr: closest approach after 40 yr
    assert rows["g1"]["status"] == "promising" and rows["g1"]["t_closest"] == pytest.approx(40.0, rel=1e-3)
    assert "existing" in capsys.readouterr().out
    assert main(["pairs", "--galaxies", str(gal), "--psrcat", str(DATA / "mini_psrcat.db"), "--out",
                 str(out)]) == 2
    assert "no column" in capsys.readouterr().err
    assert main(["pairs", "--galaxies", str(gal), "--psrcat", str(tmp_path / "none.db"), "--ra-col", "RA",
                 "--dec-col", "DEC", "--out", str(out)]) == 2


def test_exptime_and_swept_area(capsys):
    assert main(["exptime", "--mag-j", "19.496", "--photons", "1.4e8", "--box", "0.28", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["hours"] == pytest.approx(20.8, rel=0.05)  # paper Table 4
    assert main(["exptime", "--mag-j", "20", "--telescope", "hubble2"]) == 2
    assert "unknown telescope" in capsys.readouterr().err
    assert main(["exptime", "--mag-j", "20", "--photons", "-5"]) == 2
    capsys.readouterr()
    assert main(["swept-area", "--paper", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["expected_galaxies"] == pytest.approx(0.85, abs=0.005)
    assert main(["swept-area", "--psrcat", str(DATA / "mini_psrcat.db"), "--years", "10", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    # (500 + 10 default) mas/yr x 10 yr x 10 x 0.01"
    assert r["area_arcsec2"] == pytest.approx(0.510 * 10 * 0.1)


def test_forecast_tiny(capsys):
    from nsmass.survey.exptime import photons_in_time

    assert main(["forecast", "--mag-j", "18", "--hours", "2", "--box", "0.084", "--nmax", "6", "--beta", "0.02",
                 "--theta-e", "0.006", "--realizations", "3", "--distance-err", "0.2", "--json",
                 "--no-progress"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["n"] == 3 and r["photons"] == pytest.approx(photons_in_time(18, 7200, "tmt", box_arcsec=0.084))
    # M ∝ theta_E^2 D_L: the mass error holds the distance error in quadrature
    assert r["mass_rel_err"] == pytest.approx((4 * r["theta_rel_err"] ** 2 + 0.2**2) ** 0.5, rel=1e-12)
    assert r["mass_rel_err"] > 0.2 and {"at_bracket_edge", "bias", "warnings"} <= set(r)
    assert main(["forecast", "--mag-j", "18", "--hours", "-1"]) == 2


def test_pairs_without_out_writes_no_file(tmp_path, capsys, monkeypatch):
    gal = tmp_path / "gal.csv"
    Table({"RA": [200.0], "DEC": [10.0]}).write(gal)
    monkeypatch.chdir(tmp_path)
    assert main(["pairs", "--galaxies", str(gal), "--psrcat", str(DATA / "mini_psrcat.db"), "--ra-col", "RA",
                 "--dec-col", "DEC"]) == 0
    assert not (tmp_path / "pairs.ecsv").exists()


def test_forecast_with_the_telescope_psf_is_less_precise(capsys):
    """Same photons, same seeds: the 30-m J-band Airy PSF (lambda/D = 8.6 mas ~ theta_E)
    doubles the theta_E scatter (measured 0.24 % -> 0.48 % at theta_E = 0.008")."""
    args = ["forecast", "--mag-j", "18", "--hours", "2", "--box", "0.084", "--nmax", "6", "--beta", "0.02",
            "--theta-e", "0.008", "--realizations", "12", "--json", "--no-progress"]
    assert main(args) == 0
    plain = json.loads(capsys.readouterr().out)
    assert main(args + ["--psf-preset", "airy"]) == 0
    psf = json.loads(capsys.readouterr().out)
    assert plain["psf"] is None and plain["method"] == "fast"
    assert psf["psf"].startswith("airy") and psf["method"] == "fast"
    assert psf["theta_rel_err"] > 1.4 * plain["theta_rel_err"]


def test_forecast_carries_the_lens_light(capsys):
    """A luminous lens in the forecast: 2e4 photons from the lens (~4 sigma of the sky in the
    core), fitted as a point through the J-band PSF -- theta_E unbiased (within 3 standard
    errors of the MC mean, the campaign's own bias check; measured -0.3 %, -1.6 se); fitted
    dark, the same forecast is -3.9 % (-21 se) and warns."""
    args = ["forecast", "--mag-j", "18", "--hours", "2", "--box", "0.084", "--nmax", "6", "--beta", "0.02",
            "--theta-e", "0.008", "--realizations", "8", "--json", "--no-progress", "--psf-preset", "airy",
            "--lens-flux", "2e4", "--lens-light", "point"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["lens_light"] == "point" and out["lens_flux_true"] == 2e4 and out["psf"].startswith("airy")
    assert abs(out["bias_standard_errors"]) < 3, out


def test_pairs_feed_forecast(tmp_path, capsys, psrcat_subset):
    """A pairs table (the columns nsmass pairs writes) into forecast --pairs: J0437-4715's
    parallax 6.37 +- 0.09 mas gives D = 157 pc and theta_E = sqrt(4 G M / (c^2 D)) for
    1.4 Msun (by hand with astropy's constants); a pair passing outside the box and a pulsar
    without a distance get a reason, not a number."""
    import astropy.constants as const
    import astropy.units as u

    db = psrcat_subset
    pairs = tmp_path / "pairs.ecsv"
    Table({"pulsar": ["J0437-4715", "J0437-4715", "J0002+6216"], "galaxy": ["g1", "g2", "g3"],
           "status": ["promising", "existing", "promising"], "sep_now": [1.0, 2.0, 1.0],
           "sep_min": [0.012, 2.0, 0.01], "t_closest": [12.0, 0.0, 5.0], "epoch_closest": [2038.0, 2026.0, 2031.0],
           "mag": [18.0, 18.0, 18.0]}).write(pairs, format="ascii.ecsv")
    out = tmp_path / "forecast.ecsv"
    assert main(["forecast", "--pairs", str(pairs), "--psrcat", str(db), "--hours", "2", "--box", "0.084",
                 "--nmax", "5", "--beta", "0.02", "--realizations", "3", "--json", "--no-progress",
                 "--out", str(out)]) == 0
    rows = json.loads(capsys.readouterr().out)["pairs"]
    d = 1000 / 6.37
    theta = float(np.sqrt(4 * const.G * 1.4 * const.M_sun / (const.c**2 * d * u.pc)).decompose() * u.rad.to(u.arcsec))
    r = rows[0]
    assert r["distance_pc"] == pytest.approx(d, rel=1e-12) and r["distance_rel_err"] == pytest.approx(0.09 / 6.37)
    assert r["theta_e_expected"] == pytest.approx(theta, rel=1e-6) and r["epoch_closest"] == 2038.0
    assert np.hypot(*r["lens_pix"]) == pytest.approx(0.012 / 0.004, rel=1e-12)
    f = r["forecast"]
    assert f["n"] == 3 and f["theta_e_true"] == r["theta_e_expected"] and f["mag_j"] == 18.0
    assert f["mass_rel_err"] == pytest.approx(np.hypot(2 * f["theta_rel_err"], 0.09 / 6.37), rel=1e-12)
    assert rows[1]["forecast"] is None and "outside" in rows[1]["reason"]
    assert rows[2]["forecast"] is None and "neither a parallax nor a DM" in rows[2]["reason"]
    back = Table.read(out, format="ascii.ecsv")
    assert list(back["pulsar"]) == ["J0437-4715", "J0437-4715", "J0002+6216"]
    assert back["mass_rel_err"][0] == pytest.approx(f["mass_rel_err"])
    # bad tables
    bad = tmp_path / "bad.ecsv"
    Table({"pulsar": ["J0437-4715"]}).write(bad, format="ascii.ecsv")
    assert main(["forecast", "--pairs", str(bad), "--hours", "2"]) == 2
    assert "lacks the column(s) galaxy" in capsys.readouterr().err
    assert main(["forecast", "--hours", "2"]) == 2
    assert "needs --mag-j" in capsys.readouterr().err
