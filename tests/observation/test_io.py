"""FITS layout round trip, foreign files in the same layout, and every bad-input error."""

import numpy as np
import pytest
from astropy.io import fits

from nsmass.observation.exposure import ImageData
from nsmass.errors import InputError
from nsmass.observation.io import read_fits, write_fits


def _write_foreign(path, image, variance, pixscale=0.004, mask=None, where="image"):
    """A file written with astropy alone (not nsmass): PIXSCALE only where asked."""
    hdus = [fits.PrimaryHDU()]
    img = fits.ImageHDU(image, name="IMAGE")
    if pixscale is not None and where == "image":
        img.header["PIXSCALE"] = pixscale
    if pixscale is not None and where == "primary":
        hdus[0].header["PIXSCALE"] = pixscale
    hdus += [img, fits.ImageHDU(variance, name="VARIANCE")]
    if mask is not None:
        hdus.append(fits.ImageHDU(mask.astype(np.int16), name="MASK"))
    fits.HDUList(hdus).writeto(path)


def test_round_trip_keeps_axes_and_truth(tmp_path):
    img = np.arange(12.0).reshape(3, 4)  # ny=3 rows, nx=4 columns
    write_fits(tmp_path / "a.fits", img, img + 10, 0.004, truth={"TRUE_TE": 0.005, "LENS_X": 2.5})
    d = read_fits(tmp_path / "a.fits")
    np.testing.assert_array_equal(d.image, img)
    assert d.grid.nx == 4 and d.grid.ny == 3 and d.pixscale == 0.004
    assert d.meta["TRUE_TE"] == 0.005
    with fits.open(tmp_path / "a.fits") as h:
        assert h["IMAGE"].header["NAXIS1"] == 4  # x = FITS axis 1 = columns


@pytest.mark.parametrize("where", ["image", "primary"])
def test_foreign_file_with_mask(tmp_path, where):
    img = np.ones((5, 5))
    img[1, 2] = np.nan
    mask = np.zeros((5, 5), bool)
    mask[1, 2] = True
    _write_foreign(tmp_path / "f.fits", img, np.ones((5, 5)), mask=mask, where=where)
    d = read_fits(tmp_path / "f.fits")
    assert d.n_good == 24 and d.weights[1, 2] == 0 and d.clean_image[1, 2] == 0


@pytest.mark.parametrize(
    "image,variance,mask,pixscale,match",
    [
        (np.full((3, 3), np.nan), np.ones((3, 3)), None, 0.004, "non-finite"),
        (np.ones((3, 3)), np.zeros((3, 3)), None, 0.004, "VARIANCE must be finite and > 0"),
        (np.ones((3, 3)), -np.ones((3, 3)), None, 0.004, "VARIANCE must be finite and > 0"),
        (np.ones((3, 3)), np.ones((3, 4)), None, 0.004, "does not match"),
        (np.ones((3, 3)), np.ones((3, 3)), np.ones((2, 2)), 0.004, "MASK shape"),
        (np.ones((3, 3)), np.ones((3, 3)), None, 0.0, "PIXSCALE"),
        (np.ones((3, 3)), np.ones((3, 3)), np.ones((3, 3)), 0.004, "every pixel is masked"),
    ],
)
def test_bad_data(image, variance, mask, pixscale, match):
    with pytest.raises(InputError, match=match):
        ImageData(image, variance, pixscale, mask=mask)


def test_bad_files(tmp_path):
    _write_foreign(tmp_path / "nopix.fits", np.ones((3, 3)), np.ones((3, 3)), pixscale=None)
    with pytest.raises(InputError, match="no PIXSCALE"):
        read_fits(tmp_path / "nopix.fits")
    fits.HDUList([fits.PrimaryHDU(), fits.ImageHDU(np.ones((3, 3)), name="IMAGE")]).writeto(tmp_path / "novar.fits")
    with pytest.raises(InputError, match="no VARIANCE extension"):
        read_fits(tmp_path / "novar.fits")
    (tmp_path / "junk.fits").write_text("not a fits file")
    with pytest.raises(InputError, match="not a readable FITS"):
        read_fits(tmp_path / "junk.fits")
    with pytest.raises(InputError, match="no such file"):
        read_fits(tmp_path / "missing.fits")


def test_atomic_writes_get_the_permissions_of_a_plain_write(tmp_path):
    """mkstemp makes 0600 files; renamed into place they would be unreadable to the
    user's group: outputs must get 0666 less the umask, as open(path, "w") gives."""
    import os

    from nsmass.observation.io import atomic_write_text

    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.json", "{}")
        with open(tmp_path / "plain.txt", "w") as fh:
            fh.write("x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == (tmp_path / "plain.txt").stat().st_mode & 0o777
