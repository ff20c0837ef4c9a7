"""Cross-code check against lenstronomy 1.14 (part of the test environment: it runs in CI).

lenstronomy's source-marginalised log-likelihood is -1/2 of nsmass's -2 ln L up to a
theta_E-independent constant (its shapelet normalisation), so differences between theta_E
values must agree."""

import sys
from pathlib import Path

import numpy as np

import lenstronomy  # noqa: E402,F401  (in environment.lock: a missing install must fail, not skip)

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

from _lenstronomy_ref import lenstronomy_loglike_factory  # noqa: E402

from nsmass.data import ImageData  # noqa: E402
from nsmass.inference.fit import LensLikelihood  # noqa: E402
from nsmass.model.grid import PixelGrid  # noqa: E402
from nsmass.model.shapelets import ShapeletBasis  # noqa: E402
from nsmass.model.simulate import SimulationConfig, simulate  # noqa: E402


def test_theta_e_dependence_matches_lenstronomy():
    cfg = SimulationConfig(theta_e=0.006, lens_pix=(2.5, -1.5), grid=PixelGrid(31, 31, 0.004))
    data = ImageData.from_observation(simulate(cfg, 3))
    ll = lenstronomy_loglike_factory(data.image, np.sqrt(data.variance), 0.004, 8, 0.02, cfg.lens_arcsec)
    lk = LensLikelihood(data, ShapeletBasis(0.02, 8, "triangular"), cfg.lens_pix, method="direct")
    ts = [0.002, 0.006, 0.01]
    offsets = [-2 * ll(t) - float(lk.evaluate(t).neg2lnl) for t in ts]
    assert np.ptp(offsets) < 1e-6
