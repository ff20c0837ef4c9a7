"""Mass conversion vs astropy evaluated independently, and the paper's numbers."""

import numpy as np
import pytest
from astropy import constants as c
from astropy import units as u

from nsmass.units import THETA_E_1MSUN_1PC, mass_from_theta_e, theta_e_from_mass


def astropy_theta_e(m, d):
    return (np.sqrt(4 * c.G * m * u.M_sun / (c.c**2 * d * u.pc)) * u.rad).to(u.arcsec).value


@pytest.mark.parametrize("m,d,paper", [(1.4, 160.0, 0.0084), (1.4, 1700.0, 0.0026)])
def test_theta_e_vs_astropy_and_paper(m, d, paper):
    t = theta_e_from_mass(m, d)
    assert t == pytest.approx(astropy_theta_e(m, d), rel=1e-12)
    assert t == pytest.approx(paper, abs=1e-4)  # 1.4 Msun at 160 pc ~ 0.0084", at 1.7 kpc ~ 0.0026"
    assert mass_from_theta_e(t, d) == pytest.approx(m, rel=1e-12)


def test_prefactor_and_finite_source():
    assert THETA_E_1MSUN_1PC == pytest.approx(0.0902, abs=5e-4)  # the paper's eq. 1: 0.09"
    # D_S = 2 D_L halves theta_E^2
    assert theta_e_from_mass(1.0, 100.0, 200.0) ** 2 == pytest.approx(0.5 * theta_e_from_mass(1.0, 100.0) ** 2)
    with pytest.raises(ValueError, match="lens distance"):
        theta_e_from_mass(1.0, -5.0)
    with pytest.raises(ValueError, match="source distance"):
        theta_e_from_mass(1.0, 100.0, 50.0)
