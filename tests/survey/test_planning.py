"""Swept area and expected counts with the paper's inputs, Table 4, sky ratios, and the
box light fraction vs a direct 2-D integral."""

import numpy as np
import pytest
from scipy.integrate import dblquad, quad

from nsmass.errors import InputError
from nsmass.survey.exptime import box_fraction, exposure_time, get_telescope, sky_ratio
from nsmass.survey.probability import expected_galaxies, galaxy_density, swept_area


def test_paper_expected_counts():
    # paper: 26.51 arcsec^2 (theta_E = 0.01") and 13.25 (0.005") in 15 yr; 115 per arcmin^2
    assert expected_galaxies(26.51, 115) == pytest.approx(0.85, abs=0.005)
    assert expected_galaxies(13.25, 115) == pytest.approx(0.42, abs=0.005)
    # the density nsmass computes at the paper's limit (J = 24.48, J - K = 1) gives the paper's 0.85
    assert expected_galaxies(26.51, galaxy_density(24.48, band="J")) == pytest.approx(0.85, abs=0.005)
    # Gardner, Cowie & Wainscoat (1993): counts grow by 10^0.3 = 2.0x per K magnitude at the faint end
    assert galaxy_density(23.48, band="K") / galaxy_density(22.48, band="K") == pytest.approx(1.995, rel=1e-3)


def test_swept_area_arithmetic():
    area, skipped = swept_area([20.0, np.nan], 15, theta_e=0.01)
    # (20 + 10 default) mas/yr x 15 yr x 10 x 0.01" = 30e-3 * 15 * 0.1 arcsec^2
    assert area == pytest.approx(30e-3 * 15 * 0.1) and skipped == 0
    with pytest.raises(InputError):
        swept_area([1.0], -1)


def test_box_fraction_vs_direct_integral():
    f = box_fraction(0.284)
    I = lambda r: np.exp(-7.67 * np.sqrt(r * r + 0.008**2) ** 0.25)  # noqa: E731
    tot = quad(lambda r: 2 * np.pi * r * I(r), 0, 60, limit=500, points=[0.008, 0.1, 1])[0]
    box = dblquad(lambda y, x: I(np.hypot(x, y)), -0.142, 0.142, -0.142, 0.142, epsabs=1e-11)[0]
    assert f == pytest.approx(box / tot, rel=2e-4)


@pytest.mark.parametrize("mag,hours", [(18.0, 5.3), (19.496, 20.8), (20.0, 33.2), (20.28, 42.9), (22.0, 209.02)])
def test_table4(mag, hours):
    assert exposure_time(mag, 1.4e8, "tmt", box_arcsec=0.28) / 3600 == pytest.approx(hours, rel=0.05)


def test_sky_ratios():
    assert sky_ratio(19.86, 16.75, 0.284) == pytest.approx(12.5, rel=0.05)
    assert sky_ratio(19.50, 16.75, 0.28) == pytest.approx(9.0, rel=0.05)


def test_bad_inputs():
    with pytest.raises(InputError, match="unknown telescope"):
        get_telescope("hubble2")
    with pytest.raises(InputError, match="photon"):
        exposure_time(20, -1)
