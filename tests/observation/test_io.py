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


def _with_headers(path, image=None, primary=None, psf=None):
    """A foreign file whose keywords sit where asked: ``image``/``primary``/``psf`` header dicts."""
    hdus = [fits.PrimaryHDU()]
    hdus[0].header.update(primary or {})
    img = fits.ImageHDU(np.ones((5, 5)), name="IMAGE")
    img.header.update(image or {})
    hdus += [img, fits.ImageHDU(np.ones((5, 5)), name="VARIANCE")]
    if psf is not None:
        k = np.zeros((9, 9))
        k[4, 4] = 1.0
        k[3:6, 3:6] += 0.1
        h = fits.ImageHDU(k, name="PSF")
        h.header.update(psf)
        hdus.append(h)
    fits.HDUList(hdus).writeto(path)


def test_keywords_come_from_the_extension_they_describe_else_the_primary(tmp_path):
    """SKYPIX and PIXSCALE in the IMAGE header alone are read (issue 44: SKYPIX was read from the
    primary only); PSFSCALE and PSFTYPE in the primary alone serve the PSF extension (INHERIT);
    DATE-OBS in the IMAGE header alone dates the frame."""
    _with_headers(tmp_path / "a.fits", image={"PIXSCALE": 0.004, "SKYPIX": 812.5, "DATE-OBS": "2027-03-01T00:00:00"},
                  primary={"PSFSCALE": 0.002, "PSFTYPE": "OPTICAL"}, psf={})
    d = read_fits(tmp_path / "a.fits")
    assert d.pixscale == 0.004 and d.sky == 812.5 and d.meta["SKYPIX"] == 812.5
    assert d.psf.scale == 0.002 and d.psf.kind == "optical"
    assert d.epoch.utc.isot.startswith("2027-03-01T00:00:00")
    _with_headers(tmp_path / "b.fits", image={"PIXSCALE": 0.004}, primary={"PIXSCALE": 0.004, "SKYPIX": 10.0})
    assert read_fits(tmp_path / "b.fits").sky == 10.0  # (the same value in both headers is no conflict)


@pytest.mark.parametrize("image, primary, psf, needle", [
    ({"PIXSCALE": 0.004}, {"PIXSCALE": 0.005}, None, "PIXSCALE = 0.004 in the IMAGE header disagrees"),
    ({"PIXSCALE": 0.004, "SKYPIX": 800.0}, {"SKYPIX": 810.0}, None, "SKYPIX = 800.0 in the IMAGE header disagrees"),
    ({"PIXSCALE": 0.004}, {"PSFSCALE": 0.001}, {"PSFSCALE": 0.002}, "PSFSCALE = 0.002 in the PSF header disagrees"),
    ({"PIXSCALE": 0.004, "DATE-OBS": "2027-03-01"}, {"DATE-OBS": "2027-03-02"}, None, "observation time in the IMAGE"),
])
def test_a_keyword_that_disagrees_between_the_headers_is_refused(tmp_path, image, primary, psf, needle):
    _with_headers(tmp_path / "c.fits", image=image, primary=primary, psf=psf)
    with pytest.raises(InputError, match="fix one of them") as exc:
        read_fits(tmp_path / "c.fits")
    assert needle in str(exc.value)
