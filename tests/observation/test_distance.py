"""DM distances through NE2025 (mwprop): against timing parallaxes, against the model's own
distance-to-DM integral, and the choice of distance prior that ``sample`` makes from them."""

import argparse
import math

import numpy as np
import pytest

from nsmass.observation.distance import NE2025_SIGMA_LN, ne2025_distance_pc
from nsmass.observation.ephemeris import YMW16_SIGMA_LN, from_par, from_psrcat
from nsmass.errors import InputError

pytest.importorskip("mwprop", reason="mwprop (NE2025) is not installed: pip install mwprop")


@pytest.fixture(scope="module")
def db(psrcat_subset):
    return psrcat_subset


# psrcat 1.59: the four pulsars with the most significant parallaxes (PX / PX_ERR > 40)
PRECISE = ("J2222-0137", "J0437-4715", "J1022+1001", "J0953+0755")


def test_ne2025_distance_agrees_with_the_timing_parallax(db):
    """NE2025's DM distance within 2 sigma_ln of 1/PX for the catalogue's best parallaxes
    (measured offsets ln(D_DM PX) = +0.16, -0.11, -0.04, -0.02)."""
    for name in PRECISE:
        e = from_psrcat(name, db)
        d = ne2025_distance_pc(e.ra_deg, e.dec_deg, e.dm)
        assert abs(math.log(d * e.parallax_mas / 1000.0)) < 2 * NE2025_SIGMA_LN, (name, d)


def test_ne2025_distance_inverts_the_models_own_dm_integral(db):
    """mwprop's distance -> DM integral along the same (l, b) at our distance gives the DM
    back (to its 1 % integration tolerance): the sightline and the pc/kpc units are right."""
    from astropy.coordinates import SkyCoord

    from mwprop.nemod.NE2025 import ne2025

    e = from_psrcat("J1022+1001", db)
    d = ne2025_distance_pc(e.ra_deg, e.dec_deg, e.dm)
    g = SkyCoord(e.ra_deg, e.dec_deg, unit="deg").galactic
    _, v, _, _ = ne2025(float(g.l.deg), float(g.b.deg), d / 1000.0, -1, classic=False)
    assert float(v["DM"]) == pytest.approx(e.dm, rel=0.01)


def test_a_dm_beyond_the_sightlines_column_is_refused():
    # towards the Galactic pole the whole NE2025 column is below 30 pc cm^-3 (mwprop flags the
    # distance as a lower limit): a DM of 30 there has no distance
    from astropy.coordinates import SkyCoord

    c = SkyCoord(l=180.0, b=89.0, unit="deg", frame="galactic").icrs
    with pytest.raises(InputError, match="lower limit"):
        ne2025_distance_pc(float(c.ra.deg), float(c.dec.deg), 30.0)
    with pytest.raises(InputError, match="positive, finite DM"):
        ne2025_distance_pc(float(c.ra.deg), float(c.dec.deg), float("nan"))


PAR_NO_PX = """PSRJ           J1022+1001
RAJ            10:22:57.9957  1  0.00001
DECJ           +10:01:52.765  1  0.0004
PMRA           -14.92         1  0.03
PMDEC          5.61           1  0.02
POSEPOCH       55000
PEPOCH         55000
F0             60.7794479566  1
DM             10.2521
UNITS          TDB
"""


def test_sample_takes_a_par_files_dm_through_ne2025(db, tmp_path, monkeypatch):
    """A timing solution without a parallax: ``sample`` takes the DM distance from NE2025
    (the same number as ne2025_distance_pc), names it, and says what to install without mwprop."""
    from nsmass.cli.bayes import _distance_prior

    par = tmp_path / "j1022.par"
    par.write_text(PAR_NO_PX)
    e = from_par(par)
    ns = argparse.Namespace(parallax_mas=None, parallax_err_mas=None, distance_pc=None, distance_err=None,
                            distance_kind="gaussian", dm_model="auto")
    prior, why = _distance_prior(ns, e)
    assert (prior.kind, prior.error) == ("lognormal", NE2025_SIGMA_LN) and "NE2025" in why
    assert prior.value == pytest.approx(ne2025_distance_pc(e.ra_deg, e.dec_deg, 10.2521), rel=1e-12)
    # the catalogue entry of the same pulsar (it has a parallax) with --dm-model ymw16 and no parallax
    from dataclasses import replace

    c = replace(from_psrcat("J1022+1001", db), parallax_mas=None, parallax_err_mas=None)
    prior, why = c.distance_prior("ymw16")
    assert (prior.value, prior.error) == (830.0, YMW16_SIGMA_LN) and "YMW16" in why
    # without mwprop: auto falls back to the catalogue's YMW16; a .par has none, and the error says why
    monkeypatch.setattr("nsmass.observation.ephemeris.ne2025_available", lambda: False)
    assert "YMW16" in c.distance_prior()[1]
    with pytest.raises(InputError, match="pip install mwprop"):
        _distance_prior(ns, e)


def test_distance_command_lists_every_distance_and_the_prior_sample_takes(db, capsys):
    """``nsmass distance``: 1/PX by hand, NE2025 as ne2025_distance_pc, psrcat's YMW16, the
    prior sample would take (the parallax first) and theta_E = sqrt(4 G M / (c^2 D)) by hand."""
    import json

    import astropy.constants as const
    import astropy.units as u

    from nsmass.cli import main

    assert main(["distance", "--pulsar", "J1022+1001", "--psrcat", str(db), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    e = from_psrcat("J1022+1001", db)
    assert out["parallax_distance_pc"] == pytest.approx(1000 / 1.425, rel=1e-12) and out["ymw16_pc"] == 830.0
    assert out["ne2025_pc"] == pytest.approx(ne2025_distance_pc(e.ra_deg, e.dec_deg, e.dm), rel=1e-12)
    assert out["prior"].startswith("parallax 1.425 +- 0.025 mas") and out["distance_pc"] == out["parallax_distance_pc"]
    want = float(np.sqrt(4 * const.G * 1.4 * const.M_sun / (const.c**2 * out["distance_pc"] * u.pc)).decompose()
                 * u.rad.to(u.arcsec))
    assert out["theta_e_expected"] == pytest.approx(want, rel=1e-6)
    # no parallax: the catalogue's YMW16 on request
    assert main(["distance", "--pulsar", "J0014+4746", "--psrcat", str(db), "--dm-model", "ymw16"]) == 0
    assert "DM distance 1780 pc (YMW16" in capsys.readouterr().out
    assert main(["distance", "--par", "x.par", "--psrcat", str(db)]) == 2
    assert "--psrcat is the catalogue for --pulsar" in capsys.readouterr().err
