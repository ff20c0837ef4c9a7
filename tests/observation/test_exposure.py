"""The Exposure: pixels, variance, mask, PSF and sky travel together from the file to the
likelihood and the NumPyro model, and give the same numbers as the same pieces passed
one by one."""

import numpy as np
import pytest

from nsmass.observation.exposure import Exposure, ImageData
from nsmass.errors import InputError
from nsmass.inference.fit import LensLikelihood
from nsmass.observation.io import read_fits, write_fits
from nsmass.model import PixelGrid, ShapeletBasis
from nsmass.model.bayes import LensModelSpec
from nsmass.model.instrument import Instrument
from nsmass.model.priors import LensPrior, StrengthPrior
from nsmass.model.psf import PSF

GRID = PixelGrid(15, 15, 0.004)
PSF_J = PSF.gaussian(0.008, 0.002)


@pytest.fixture(scope="module")
def exposure_file(tmp_path_factory):
    rng = np.random.default_rng(2)
    x, y = GRID.coordinates()
    img = 500.0 * np.exp(-(x**2 + y**2) / (2 * 0.012**2)) + rng.normal(0, 15, GRID.shape)
    var = np.full(GRID.shape, 225.0)
    mask = np.zeros(GRID.shape, bool)
    mask[0, :3] = True
    path = tmp_path_factory.mktemp("exp") / "e.fits"
    write_fits(path, img, var, GRID.pixscale, mask=mask, truth={"SKYPIX": 200.0}, psf=PSF_J)
    return path


def test_the_file_reads_as_one_exposure(exposure_file):
    e = read_fits(exposure_file)
    assert isinstance(e, Exposure) and ImageData is Exposure
    assert e.sky == 200.0 and e.psf.kind == "optical" and e.psf.scale == 0.002 and int(e.mask.sum()) == 3
    inst = e.instrument()
    assert inst.supersample == 2 and inst.grid == GRID
    raw = e.raw_counts()
    assert raw[0, 0] == 0.0 and raw[5, 5] == pytest.approx(e.image[5, 5] + 200.0)
    bare = e.with_psf(None)
    assert bare.psf is None and bare.instrument() is None and e.psf is not None  # a new object


def test_likelihood_and_model_from_the_exposure_equal_the_pieces(exposure_file):
    e = read_fits(exposure_file)
    basis = ShapeletBasis(0.012, 3)
    lens = (1.5, -1.5)
    whole = LensLikelihood(e, basis, lens).evaluate(0.006)
    parts = LensLikelihood(ImageData(e.image, e.variance, e.pixscale, e.mask), basis, lens,
                           instrument=Instrument(GRID, PSF_J)).evaluate(0.006)
    assert float(whole.neg2lnl) == pytest.approx(float(parts.neg2lnl), rel=1e-12)
    # without its PSF the exposure is a different model (the PSF is really carried)
    assert abs(float(LensLikelihood(e.with_psf(None), basis, lens).evaluate(0.006).neg2lnl)
               - float(whole.neg2lnl)) > 1.0
    spec = LensModelSpec.from_exposure(e, basis, 100.0, LensPrior(*lens), StrengthPrior("theta_e", 0.0, 0.02),
                                       likelihood="gaussian")
    by_hand = LensModelSpec(GRID, basis, 100.0, LensPrior(*lens), StrengthPrior("theta_e", 0.0, 0.02), sky=200.0,
                            likelihood="gaussian", variance=e.variance, mask=e.mask,
                            instrument=Instrument(GRID, PSF_J))
    assert spec.to_dict() == by_hand.to_dict()
    np.testing.assert_array_equal(spec.variance, by_hand.variance)
    np.testing.assert_array_equal(spec.mask, by_hand.mask)


def test_bad_exposures_are_refused():
    img, var = np.ones(GRID.shape), np.ones(GRID.shape)
    with pytest.raises(InputError, match="sky level"):
        Exposure(img, var, 0.004, sky=-1.0)
    with pytest.raises(InputError, match="psf must be"):
        Exposure(img, var, 0.004, psf="gaussian")
    with pytest.raises(InputError, match="exceeds"):  # a PSF wider than the 60-mas field
        Exposure(img, var, 0.004, psf=PSF.gaussian(0.08, 0.004))
    with pytest.raises(InputError, match="sky level that was subtracted"):
        Exposure(img, var, 0.004).raw_counts()
