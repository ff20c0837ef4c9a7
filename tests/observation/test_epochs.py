"""The lens positions of several frames tied by the pulsar's timing errors
(:func:`nsmass.observation.epochs.lens_covariance`, issue 10 point 3): against the covariance written
by hand for north-up frames, and against a Monte-Carlo of the timing solution propagated
by astropy and placed through a rotated WCS."""

import math

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import SkyCoord
from astropy.time import Time

from nsmass.observation.exposure import Exposure
from nsmass.observation.ephemeris import LensEphemeris
from nsmass.observation.epochs import lens_covariance
from nsmass.errors import InputError
from nsmass.observation.sky import radec_to_offset, simple_wcs

PS = 0.004
SHAPE = (21, 21)
T0 = Time("2020-01-01T00:00:00", scale="tdb")
DATES = ["2025-03-01T00:00:00", "2026-03-01T00:00:00", "2026-09-01T00:00:00"]


def _frames(pa_deg=0.0, ra=150.0, dec=-30.0):
    return [Exposure(np.ones(SHAPE), np.ones(SHAPE), PS, wcs=simple_wcs(SHAPE, PS, ra, dec, pa_deg),
                     epoch=Time(d, scale="utc")) for d in DATES]


def test_lens_covariance_by_hand_for_north_up_frames():
    """North up, east left: x = -d alpha* / pixscale, y = d delta / pixscale, so
    cov(x_i, x_j) = (s_a^2 + s_mu_a^2 dt_i dt_j + tie^2 + frame^2 [i = j]) / pixscale^2
    (dt in Julian years from POSEPOCH), likewise for y, and x is uncorrelated with y."""
    eph = LensEphemeris(150.0, -30.0, pmra=40.0, pmdec=-25.0, ref_epoch=T0, ra_err_mas=2.0, dec_err_mas=3.0,
                        pmra_err=0.5, pmdec_err=0.8)
    tie, own = 1.0, 1.5
    cov = lens_covariance(_frames(), eph, frame_tie_mas=tie, frame_err_mas=own)
    dt = np.array([(Time(d, scale="utc") - T0).to_value(u.yr) for d in DATES])
    ps_mas = PS * 1e3
    for s0, smu, sl in ((2.0, 0.5, slice(0, 3)), (3.0, 0.8, slice(3, 6))):
        want = (s0**2 + tie**2 + smu**2 * np.outer(dt, dt) + own**2 * np.eye(3)) / ps_mas**2
        np.testing.assert_allclose(cov[sl, sl], want, rtol=2e-6)
    np.testing.assert_allclose(cov[:3, 3:], 0.0, atol=2e-6 * cov.max())
    # the diagonal is each frame's error_mas (no parallax here), in pixels
    for f, d in enumerate(DATES):
        sx, sy = eph.error_mas(Time(d, scale="utc"), tie)
        assert math.sqrt(cov[f, f]) == pytest.approx(math.hypot(sx, own) / ps_mas, rel=2e-6)
        assert math.sqrt(cov[3 + f, 3 + f]) == pytest.approx(math.hypot(sy, own) / ps_mas, rel=2e-6)


def test_lens_covariance_matches_a_monte_carlo_of_the_timing_solution():
    """Draw the timing solution from its errors, propagate each draw with astropy's
    ``apply_space_motion``, add the common frame tie and each frame's own WCS error, place
    it through rotated WCSs (PA 30 deg): the sample covariance of the pixel positions
    agrees with ``lens_covariance`` within 5 of its standard errors, element by element."""
    rng = np.random.default_rng(3)
    n = 4000
    eph = LensEphemeris(150.0, -30.0, pmra=40.0, pmdec=-25.0, ref_epoch=T0, ra_err_mas=2.0, dec_err_mas=1.0,
                        pmra_err=0.6, pmdec_err=0.3)
    tie, own = 0.7, 0.5
    frames = _frames(pa_deg=30.0)
    cov = lens_covariance(frames, eph, frame_tie_mas=tie, frame_err_mas=own)
    cosd = math.cos(math.radians(-30.0))
    da = rng.normal(0, math.hypot(2.0, tie), n)  # position at POSEPOCH and the tie: one offset for all frames
    dd = rng.normal(0, math.hypot(1.0, tie), n)
    c = SkyCoord(ra=(150.0 + da / 3.6e6 / cosd) * u.deg, dec=(-30.0 + dd / 3.6e6) * u.deg,
                 pm_ra_cosdec=(40.0 + rng.normal(0, 0.6, n)) * u.mas / u.yr,
                 pm_dec=(-25.0 + rng.normal(0, 0.3, n)) * u.mas / u.yr, distance=1 * u.kpc,
                 radial_velocity=0 * u.km / u.s, obstime=T0, frame="icrs")
    xs, ys = [], []
    for e in frames:
        m = c.apply_space_motion(new_obstime=e.epoch)
        own_a, own_d = rng.normal(0, own, n), rng.normal(0, own, n)
        seen = SkyCoord(ra=m.ra + own_a / cosd * u.mas, dec=m.dec + own_d * u.mas, frame="icrs")
        x, y = e.wcs.world_to_pixel(seen)
        xs.append(x)
        ys.append(y)
    sample = np.cov(np.vstack(xs + ys))
    se = np.sqrt((np.outer(np.diag(cov), np.diag(cov)) + cov**2) / n)
    assert np.all(np.abs(sample - cov) < 5 * se), np.max(np.abs(sample - cov) / se)
    # the tie makes the frames' positions strongly correlated: what independent priors would miss
    assert cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1]) > 0.5


def test_parallax_error_enters_through_the_parallax_factor():
    """A parallax known to +- 1 mas: the extra variance at each epoch is (1 mas x the
    parallax displacement per mas)^2, the displacement computed here as the difference of
    two propagations 1 mas apart in parallax."""
    from nsmass.observation.sky import propagate

    eph = LensEphemeris(150.0, 10.0, pmra=10.0, pmdec=5.0, ref_epoch=T0, parallax_mas=5.0, parallax_err_mas=1.0)
    base = LensEphemeris(150.0, 10.0, pmra=10.0, pmdec=5.0, ref_epoch=T0, parallax_mas=5.0)
    frames = _frames(ra=150.0, dec=10.0)
    extra = np.diag(lens_covariance(frames, eph, frame_tie_mas=0.0)) - np.diag(lens_covariance(frames, base,
                                                                                               frame_tie_mas=0.0))
    for f, e in enumerate(frames):
        p = [radec_to_offset(e.wcs, SHAPE, propagate(150.0, 10.0, 10.0, 5.0, T0, e.epoch, parallax_mas=q))
             for q in (4.5, 5.5)]
        assert extra[f] == pytest.approx((p[1][0] - p[0][0]) ** 2, rel=1e-4, abs=1e-10)
        assert extra[3 + f] == pytest.approx((p[1][1] - p[0][1]) ** 2, rel=1e-4, abs=1e-10)
    assert extra.max() > 1e-3  # not a vanishing term: a parallax factor ~0.2 at these dates, (0.2 / 4)^2 px^2


def test_lens_covariance_needs_wcs_and_dates():
    eph = LensEphemeris(150.0, -30.0, pmra=40.0, ref_epoch=T0)
    frames = _frames()
    with pytest.raises(InputError, match="celestial WCS"):
        lens_covariance([Exposure(np.ones(SHAPE), np.ones(SHAPE), PS, epoch=frames[0].epoch)], eph)
    with pytest.raises(InputError, match="observation date"):
        lens_covariance([Exposure(np.ones(SHAPE), np.ones(SHAPE), PS, wcs=frames[0].wcs)], eph)
