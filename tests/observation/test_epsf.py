"""``nsmass epsf``: an effective PSF built by photutils from stars in a frame, against the
analytic pixel-integrated Gaussian the stars were drawn from (erf per pixel, Poisson noise:
no nsmass code in the frame)."""

import json

import numpy as np
import pytest
from astropy.io import fits
from scipy.optimize import least_squares
from scipy.special import erf

pytest.importorskip("photutils", reason="photutils (the optional 'psf' extra) is needed for nsmass epsf")

from nsmass.cli import main  # noqa: E402
from nsmass.observation.epsf import build_epsf, find_stars  # noqa: E402
from nsmass.observation.io import read_psf  # noqa: E402

SIGMA_PIX = 1.1  # a 10.4-mas FWHM on 4-mas pixels: barely sampled, like a 30-m J-band core
NPIX = 201


def _box(u, centre):
    s = np.sqrt(2) * SIGMA_PIX
    return 0.5 * (erf((u + 0.5 - centre) / s) - erf((u - 0.5 - centre) / s))


@pytest.fixture(scope="module")
def frame():
    rng = np.random.default_rng(4)
    ax = np.arange(NPIX)
    img = np.full((NPIX, NPIX), 50.0)  # sky [counts/pixel]
    # 49 isolated stars: a 25-pixel lattice, each at a random sub-pixel phase
    g = np.arange(25, NPIX - 24, 25, dtype=float)
    cols, rows = (v.ravel() + rng.uniform(-0.5, 0.5, g.size**2) for v in np.meshgrid(g, g))
    for c, r, f in zip(cols, rows, rng.uniform(5e4, 2e5, cols.size)):
        img += f * np.outer(_box(ax, r), _box(ax, c))
    truth = np.stack([cols - (NPIX - 1) / 2, rows - (NPIX - 1) / 2], 1)  # nsmass: offsets from the central pixel
    return rng.poisson(img).astype(float), truth


def _gaussian_sigma(kernel):
    """Least-squares sigma [pixels] of a pixel-integrated Gaussian fitted to a kernel."""
    o = np.arange(kernel.shape[0]) - kernel.shape[0] // 2
    k = kernel / kernel.sum()

    def resid(p):
        b = 0.5 * (erf((o + 0.5) / (np.sqrt(2) * p[0])) - erf((o - 0.5) / (np.sqrt(2) * p[0])))
        return (p[1] * np.outer(b, b) - k).ravel()

    return least_squares(resid, [1.0, 1.0]).x[0]


def test_the_epsf_of_gaussian_stars_is_the_pixel_integrated_gaussian(frame):
    """Measured on this frame (40 isolated stars of 5e4-2e5 photons): core sigma 0.3 % wide,
    largest pixel difference 0.8 % of the peak.  (Crowded stars do much worse -- a neighbour
    in the cutout biases the stack -- so the finder keeps only isolated ones.)"""
    frame, truth = frame
    pos = find_stars(frame, 40, fwhm_pix=2.6, size=15)
    psf, info = build_epsf(frame, pos, pixscale=0.004, size=15)
    assert psf.kind == "effective" and psf.scale == 0.004 and psf.size == 15 and info["n_stars"] >= 20
    o = np.arange(15) - 7
    ref = np.outer(_box(o, 0.0), _box(o, 0.0))
    k = psf.kernel / psf.kernel.sum()
    sig = _gaussian_sigma(psf.kernel)
    xx, yy = np.meshgrid(o, o)
    print(f"ePSF from {info['n_stars']} stars: sigma {sig:.4f} px (true {SIGMA_PIX}), "
          f"max |diff| {np.abs(k - ref).max() / ref.max():.3f} of the peak")
    assert sig == pytest.approx(SIGMA_PIX, rel=0.01)
    assert np.abs(k - ref).max() < 0.02 * ref.max()
    assert np.abs(k - ref).max() > 1e-3 * ref.max()  # (an ePSF from noisy stars is not exact)
    assert abs((k * xx).sum()) < 0.01 and abs((k * yy).sum()) < 0.01  # centred on the central pixel
    # positions in nsmass's convention: the fitted star centres are the true ones
    fitted = np.asarray(info["fitted_positions_pix"])
    miss = np.min(np.hypot(*(fitted[:, None, :] - truth[None, :, :]).transpose(2, 0, 1)), axis=1)
    print(f"fitted star centres vs truth: median {np.median(miss):.3f} px, max {miss.max():.3f} px")
    assert np.median(miss) < 0.02 and miss.max() < 0.05


def test_cli_writes_a_psf_that_psf_flags_read(frame, tmp_path, capsys):
    frame = frame[0]
    path = tmp_path / "stars.fits"
    h = fits.PrimaryHDU(frame)
    h.header["PIXSCALE"] = 0.004
    h.writeto(path)
    out, plot = tmp_path / "epsf.fits", tmp_path / "epsf.png"
    assert main(["epsf", str(path), "--find", "25", "--fwhm-pix", "2.6", "--out", str(out), "--plot", str(plot),
                 "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    psf = read_psf(out, 0.004)
    assert psf.kind == "effective" and psf.scale == 0.004
    assert fits.getheader(out)["PSFTYPE"] == "EFFECTIVE" and fits.getheader(out)["NSTARS"] == summary["n_stars"]
    # the FWHM it reports is the Gaussian's, 2 sqrt(2 ln 2) sigma (PSF.fwhm on a 2.6-pixel core: the
    # second moment of the central pixels less the pixel width; measured -0.9 %)
    assert summary["fwhm_arcsec"] == pytest.approx(2 * np.sqrt(2 * np.log(2)) * SIGMA_PIX * 0.004, rel=0.03)
    assert plot.stat().st_size > 1000


@pytest.mark.parametrize("extra, message", [
    (["--stars", "1", "2", "3"], "x y pairs"),
    (["--stars", "98", "0"], "edge"),
    (["--size", "14"], "odd number"),
])
def test_bad_epsf_input_exits_2(frame, tmp_path, capsys, extra, message):
    path = tmp_path / "stars.fits"
    fits.PrimaryHDU(frame[0]).writeto(path)
    assert main(["epsf", str(path), "--pixscale", "0.004", "--out", str(tmp_path / "p.fits")] + extra) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "p.fits").exists()
