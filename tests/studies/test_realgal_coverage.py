"""A small real-galaxy coverage check in CI: HST AEGIS stamps (tests/data/galaxies) rendered by
lenstronomy (nsmass.studies.render: padded field, whole kernel on 3 x 3 sub-pixels), never by
nsmass's simulator, fitted with shapelets whose beta and order-law prior the evidence chooses
(n_max held at 8 to keep it small) -- the full study is ``nsmass reproduce realgal``."""

import math

import numpy as np
import pytest
from scipy.stats import binom

from nsmass.inference.fit import LensLikelihood
from nsmass.inference.source import choose_source
from nsmass.inference.systematics import coverage, load_systematic, total_errors
from nsmass.studies.realgal import THETA_RANGE, draw_image

GALAXIES = __import__("pathlib").Path(__file__).resolve().parents[1] / "data" / "galaxies"
N_IMAGES, SEED, NMAX = 16, 11, 8


def _bounds(share, n=N_IMAGES):
    """The range of covered counts a true ``share`` gives with 99.73 % probability (3 sigma)."""
    return binom.ppf(0.00135, n, share) / n, binom.ppf(0.99865, n, share) / n


@pytest.fixture(scope="module")
def fits():
    lo, hi = THETA_RANGE
    out = []
    for i in range(N_IMAGES):
        data, truth = draw_image(i, SEED, GALAXIES, quick=True)
        lens_light = "point" if truth["lens_flux"] else None
        ch = choose_source(data, truth["lens_pix"], math.sqrt(lo * hi), lens_light=lens_light, n_max=NMAX)
        lk = LensLikelihood(data, ch.basis, truth["lens_pix"], theta_e_max=hi, prior_sigma=ch.prior_sigma,
                            method="direct", lens_light=lens_light)
        out.append((truth["theta_e"], lk.best_fit(lo, hi, n_grid=12)))
    return out


def test_the_calibrated_intervals_cover_real_galaxies(fits):
    """With the shipped factors (calibrated on the full study's 41 x 41 images: a different
    set-up, so a loose check) the 68 % and 95 % intervals cover within the binomial 3-sigma
    range of their share of 16 images (measured: 50 % / 69 % with the statistical errors alone,
    69 % / 94 % with the factors; the binomial range of the 95 % interval starts at 75 %)."""
    sy = load_systematic("auto")
    if sy is None:
        pytest.skip("no calibration shipped (benchmarks/calibrate_source_systematic.py writes it)")
    t = np.array([tt for tt, _ in fits])
    th = np.array([f.theta_e for _, f in fits])
    em, ep = np.array([f.err_minus for _, f in fits]), np.array([f.err_plus for _, f in fits])
    c68 = coverage(t, th, *total_errors(em, ep, sy.scale, sy.floor, th), 1.0)
    c95 = coverage(t, th, *total_errors(em, ep, sy.scale95, sy.floor95, th), 1.96)
    lo68, hi68 = _bounds(0.68)
    lo95, _ = _bounds(0.95)
    print(f"coverage: statistical {coverage(t, th, em, ep):.2f} / {coverage(t, th, em, ep, 1.96):.2f}, "
          f"with the factors {c68:.2f} / {c95:.2f}")
    assert lo68 <= c68 <= hi68 and c95 >= lo95
    # no fit ran to the end of the range (the basin search finds the wells between grid points)
    assert np.all((th > THETA_RANGE[0] * 1.01) & (th < THETA_RANGE[1] * 0.99))
