"""One flag vocabulary (nsmass.cli.vocabulary): values with units, one name per concept,
old spellings as deprecated aliases that mean exactly the same, two spellings refused.
All at parse level: nothing is fitted."""

import pytest
from astropy import units as u
from astropy.time import Time

from nsmass.cli import build_parser
from nsmass.cli.bayes import _distance_err_pc, _lens_err_flags
from nsmass.cli.vocabulary import parse_epoch, resolve_aliases
from nsmass.errors import InputError

SAMPLE = ["sample", "x.fits", "--lens-pix", "1.5", "0.5", "--out", "p.nc"]


def parsed(argv, capsys=None):
    a = build_parser().parse_args(argv)
    resolve_aliases(a, argv[0])
    return a


@pytest.mark.parametrize("old, new, mas, pix", [
    (["--lens-err-mas", "2"], ["--lens-err", "2mas"], 2.0, 0.0),
    (["--lens-err-arcsec", "0.002"], ["--lens-err", "0.002arcsec"], 2.0, 0.0),
    (["--lens-err-pix", "0.5"], ["--lens-err", "0.5pix"], None, 0.5),
])
def test_lens_error_old_and_new_spellings_agree(old, new, mas, pix, capsys):
    a_new = parsed(SAMPLE + new)
    capsys.readouterr()
    a_old = parsed(SAMPLE + old)
    assert f"{old[0]} is deprecated: write --lens-err" in capsys.readouterr().err
    for a in (a_new, a_old):
        _lens_err_flags(a)
        assert a.lens_err_pix == pytest.approx(pix)
        assert (a.lens_err_mas is None) if mas is None else a.lens_err_mas == pytest.approx(mas, rel=1e-12)


def test_two_spellings_of_one_flag_are_refused():
    with pytest.raises(InputError, match="spellings of one flag"):
        parsed(SAMPLE + ["--lens-err", "2mas", "--lens-err-pix", "1"])
    with pytest.raises(InputError, match="--lens-err-pix and --lens-err-mas"):
        parsed(SAMPLE + ["--lens-err-pix", "1", "--lens-err-mas", "2"])
    with pytest.raises(InputError, match="give --coef-sigma once"):
        parsed(["scan", "x.fits", "--lens-pix", "1.5", "0.5", "--grid", "0.002", "0.01", "5", "--coef-sigma", "3",
                "--prior-sigma", "4"])


def test_distance_error_as_a_length_or_a_fraction(capsys):
    a = parsed(SAMPLE + ["--distance-pc", "300", "--distance-err", "10%"])
    assert _distance_err_pc(a.distance_err, 300.0) == pytest.approx(30.0)
    a = parsed(SAMPLE + ["--distance-pc", "300", "--distance-err", "0.03kpc"])
    assert _distance_err_pc(a.distance_err, 300.0) == pytest.approx(30.0)
    a = parsed(SAMPLE + ["--distance-pc", "300", "--distance-err-pc", "30"])
    assert _distance_err_pc(a.distance_err, 300.0) == pytest.approx(30.0)
    f = parsed(["forecast", "--hours", "1", "--mag-j", "22", "--distance-frac-err", "0.2"])
    g = parsed(["forecast", "--hours", "1", "--mag-j", "22", "--distance-err", "20%"])
    assert f.distance_err.to_value(u.one) == pytest.approx(g.distance_err.to_value(u.one)) == pytest.approx(0.2)
    assert parsed(["forecast", "--hours", "1"]).distance_err.to_value(u.one) == pytest.approx(0.1)


@pytest.mark.parametrize("flag, bad, needle", [("--lens-err", "2pc", "convertible to mas or pix"),
                                               ("--lens-err", "-1mas", ">= 0"),
                                               ("--distance-err", "2mas", "convertible to pc or %")])
def test_a_value_in_the_wrong_unit_is_refused_at_parse_time(flag, bad, needle, capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(SAMPLE + [f"{flag}={bad}"])
    assert e.value.code == 2 and needle in capsys.readouterr().err


def test_one_name_per_concept_with_the_old_as_alias(capsys):
    assert parsed(["mc", "--theta-e", "0.005", "--batch", "3"]).batch == parsed(["mc", "--theta-e", "0.005",
                                                                                   "--chunk", "3"]).batch == 3
    assert parsed(["mc", "--theta-e", "0.005"]).batch == 8
    assert parsed(["compare", "--out", "o", "--mc", "7"]).realizations == 7
    assert parsed(["compare", "--out", "o", "--realizations", "7"]).realizations == 7
    assert parsed(["scan", "x.fits", "--lens-pix", "1.5", "0.5", "--grid", "0.002", "0.01", "5", "--prior-sigma",
                   "4"]).prior_sigma == 4.0


def test_one_epoch_rule_for_every_flag():
    assert parse_epoch("51544.5", "--pos-epoch").tdb.mjd == pytest.approx(51544.5)
    assert parse_epoch("J2000", "--epoch").jyear == pytest.approx(2000.0)
    t = parse_epoch("2025-06-01T12:00:00", "--date-obs")
    assert t.scale == "utc" and t == Time("2025-06-01T12:00:00", scale="utc")
    with pytest.raises(InputError, match="--pos-epoch 'soon' is neither an MJD"):
        parse_epoch("soon", "--pos-epoch")
