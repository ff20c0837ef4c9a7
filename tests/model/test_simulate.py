"""Simulator: the paper's set-up numbers, eq. 10 evaluated independently, Poisson
statistics, surface-brightness conservation, Sersic b_n vs scipy."""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import gammaincinv

from nsmass.errors import InputError
from nsmass.model.core.profiles import sersic, sersic_bn
from nsmass.model.pixels import PixelGrid
from nsmass.model.simulate import SimulationConfig, SourceProfile, mean_counts, simulate

GALAXIES = Path(__file__).resolve().parents[1] / "data" / "galaxies"  # a copy of ../shared's


def devauc_numpy(r, re=1.0, rc=0.008):
    return np.exp(-7.67 * np.sqrt((r / re) ** 2 + (rc / re) ** 2) ** 0.25)


def test_paper_setup_numbers():
    cfg = SimulationConfig()
    assert cfg.grid.field == pytest.approx((0.284, 0.284))  # paper: 0.284" x 0.284"
    assert cfg.sky_per_pixel == pytest.approx(12.5 * 3.5e6 / 71**2)
    lx, ly = cfg.lens_arcsec
    assert np.hypot(lx, ly) == pytest.approx(0.014, abs=2e-4)  # paper: "a distance of 0.014''"
    unlensed = SimulationConfig(theta_e=1e-12)
    assert float(np.sum(mean_counts(unlensed))) == pytest.approx(3.5e6, rel=1e-9)


def test_surface_brightness_conservation():
    """Lensed counts at each pixel = eq. 10 at the ray-traced point (numpy, by hand)."""
    cfg = SimulationConfig(theta_e=0.01, lens_pix=(2.5, -2.5))
    mu = np.asarray(mean_counts(cfg))
    x, y = cfg.grid.coordinates()
    zx, zy = cfg.lens_arcsec
    dx, dy = x - zx, y - zy
    r2 = dx * dx + dy * dy
    phx, phy = x - 1e-4 * dx / r2, y - 1e-4 * dy / r2
    norm = 3.5e6 / devauc_numpy(np.hypot(x, y)).sum()
    np.testing.assert_allclose(mu, norm * devauc_numpy(np.hypot(phx, phy)), rtol=1e-12)


def test_poisson_statistics():
    cfg = SimulationConfig()
    obs = simulate(cfg, 3)
    resid = (np.asarray(obs["raw"]) - np.asarray(obs["model"]) - cfg.sky_per_pixel) / np.sqrt(
        np.asarray(obs["model"]) + cfg.sky_per_pixel)
    n = resid.size
    assert abs(resid.mean()) < 4 / np.sqrt(n)  # 4 sigma
    assert abs(resid.var() - 1) < 4 * np.sqrt(2 / n)
    np.testing.assert_array_equal(np.asarray(obs["variance"]), np.asarray(obs["raw"]))  # sigma^2 = raw counts
    np.testing.assert_allclose(np.asarray(obs["image"]), np.asarray(obs["raw"]) - cfg.sky_per_pixel)
    again = simulate(cfg, 3)
    np.testing.assert_array_equal(np.asarray(again["raw"]), np.asarray(obs["raw"]))


def test_supersampling_converges():
    base = dict(theta_e=0.005, grid=PixelGrid(21, 21, 0.004))
    m1 = np.asarray(mean_counts(SimulationConfig(**base, supersample=1)))
    m5 = np.asarray(mean_counts(SimulationConfig(**base, supersample=5)))
    m9 = np.asarray(mean_counts(SimulationConfig(**base, supersample=9)))
    # the pixel average converges as 1/s^2: 5 -> 9 changes far less than 1 -> 5
    assert np.abs(m9 - m5).max() < 0.5 * np.abs(m5 - m1).max()


@pytest.mark.parametrize("n", [0.5, 1.0, 2.5, 4.0, 8.0])
def test_sersic_bn_halves_the_light(n):
    """b_n's definition, checked with the forward function: gamma(2n, b_n)/Gamma(2n) = 1/2."""
    from scipy.special import gammainc

    assert gammainc(2 * n, float(sersic_bn(n))) == pytest.approx(0.5, abs=1e-12)
    assert float(sersic(1.0, 0.0, 1.0, n)) == pytest.approx(1.0)  # I(R_e) = 1 by construction


@pytest.mark.parametrize("n", [2.0, 3.0, 4.0, 6.0, 10.0])
def test_sersic_bn_series_for_traced_n(n):
    """Under jit (a traced n) b_n is the Ciotti & Bertin (1999) series: within 1e-5 of the
    exact value for n >= 2, as its docstring states."""
    import jax

    traced = float(jax.jit(sersic_bn)(n))
    assert traced == pytest.approx(gammaincinv(2 * n, 0.5), rel=1e-5)


def test_bad_config():
    with pytest.raises(InputError, match="theta_E"):
        SimulationConfig(theta_e=0.0)
    with pytest.raises(InputError, match="pixel centre"):
        SimulationConfig(lens_pix=(3.0, 0.0))
    with pytest.raises(InputError, match="R_e"):
        SourceProfile(r_e=-1)


def test_image_source_interpolates_its_stamp_and_is_zero_outside():
    import json

    from nsmass.model.sources import ImageSource, from_stamp

    rng = np.random.default_rng(0)
    stamp = rng.uniform(0, 1, (9, 12))
    src = ImageSource(stamp, 0.01, cx=0.003, cy=-0.002)
    i, j = np.meshgrid(np.arange(12), np.arange(9))
    px, py = (i - 5.5) * 0.01 + 0.003, (j - 4) * 0.01 - 0.002
    np.testing.assert_allclose(np.asarray(src(jnp.asarray(px), jnp.asarray(py))), stamp, atol=1e-12)
    # halfway between two pixel centres: their mean (bilinear); beyond the stamp: zero
    mid = float(src(jnp.asarray(px[3, 4] + 0.005), jnp.asarray(py[3, 4])))
    assert mid == pytest.approx(0.5 * (stamp[3, 4] + stamp[3, 5]), abs=1e-12)
    assert float(src(jnp.asarray(1.0), jnp.asarray(0.0))) == 0.0
    s2 = from_stamp(stamp + 3.0, 0.3, sky=3.0, smooth_pix=0)
    assert s2.scale == pytest.approx(0.3 / 12) and np.allclose(s2.stamp, stamp)
    cfg = SimulationConfig(source=s2)
    assert json.loads(json.dumps(cfg.to_dict()))["source"]["shape"] == [9, 12]


def test_real_galaxy_catalogue_is_read():
    from nsmass.observation.io import read_real_galaxy

    stamp, meta = read_real_galaxy(GALAXIES / "AEGIS_F814w_catalog.fits", 1)
    assert stamp.shape == (156, 142) and meta["IDENT"] == 14886 and meta["PIXEL_SCALE"] == pytest.approx(0.03)
    with pytest.raises(InputError, match="cannot read galaxy 99"):
        read_real_galaxy(GALAXIES / "AEGIS_F814w_catalog.fits", 99)
