"""``--psf`` through the CLI: a simulated telescope image carries its PSF, scan fits with
it, and every malformed PSF is refused with a message naming the problem."""

import json

import numpy as np
import pytest
from astropy.io import fits

from nsmass.cli import main
from nsmass.observation.io import read_fits

SIM = ["simulate", "--theta-e", "0.008", "--lens-pix", "2.5", "-2.5", "--npix", "21", "--photons", "3e6",
       "--seed", "3", "--psf-preset", "airy"]


@pytest.fixture(scope="module")
def telescope_image(tmp_path_factory):
    out = tmp_path_factory.mktemp("psf") / "tmt.fits"
    assert main(SIM + ["--out", str(out)]) == 0
    return out


def test_simulated_image_carries_its_psf_and_scan_uses_it(telescope_image, capsys):
    data = read_fits(telescope_image)
    assert data.psf is not None and data.psf.kind == "optical" and data.psf.scale == pytest.approx(0.002)
    assert data.psf.fwhm() == pytest.approx(1.03 * 1.25e-6 / 30 * 206264.806, rel=0.1)  # Airy FWHM 1.03 lambda/D
    capsys.readouterr()
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(telescope_image), "--lens-pix", "2.5", "-2.5", "--grid", "0.004", "0.012", "5",
                 "--nmax", "6", "--beta", "0.02", "--json", "--no-progress", "--bias-check"]) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert out["method"] == "fast" and out["psf"].startswith("airy")  # the convolved far-field series
    best = out["best"]
    assert abs(best["theta_e"] - 0.008) < 4 * best["sigma_laplace"]
    # the bias check: the Occam shift, to first order -(d ln det A/d theta) sigma^2 / 2 with the
    # slope of (-2 ln L - chi^2) between the scan's grid points around the best fit (ln det A
    # depends on the weights alone, near-linearly); small through the diffraction-limited PSF
    chk = out["bias_check"]
    t, ld = np.array(out["theta_e"]), np.array(out["neg2lnl"]) - np.array(out["chi2"])
    i = int(np.clip(np.searchsorted(t, best["theta_e"]), 1, t.size - 1))
    first_order = -(ld[i] - ld[i - 1]) / (t[i] - t[i - 1]) * best["sigma_laplace"] ** 2 / 2
    assert chk["theta_e_refit"] - best["theta_e"] == pytest.approx(chk["bias"], rel=1e-12)
    assert chk["bias"] == pytest.approx(first_order, rel=0.3)
    assert 0 < chk["bias_sigma"] < 0.25 and not any("estimator is biased" in w for w in out["warnings"])


def _psf_file(path, data, header):
    h = fits.PrimaryHDU(np.asarray(data, float))
    for k, v in header.items():
        h.header[k] = v
    h.writeto(path, overwrite=True)
    return path


@pytest.mark.parametrize("data, header, needle", [
    (np.ones((4, 4)), {"PSFSCALE": 0.002}, "odd side"),
    (np.ones((3, 3, 3)), {"PSFSCALE": 0.002}, "2-D"),
    (np.full((5, 5), np.nan), {"PSFSCALE": 0.002}, "non-finite"),
    (np.zeros((5, 5)), {"PSFSCALE": 0.002}, "positive sum"),
    (np.ones((5, 5)), {}, "no PSFSCALE"),
    (np.ones((5, 5)), {"PSFSCALE": -1.0}, "PSFSCALE"),
    (np.ones((5, 5)), {"PSFSCALE": 0.0015}, "not the image pixel scale"),
    (np.ones((5, 5)), {"PSFSCALE": 0.002, "PSFTYPE": "FUZZY"}, "PSFTYPE"),
    (np.ones((5, 5)), {"PSFSCALE": 0.002, "PSFTYPE": "EFFECTIVE"}, "effective PSF"),
])
def test_bad_psf_files_are_refused(telescope_image, tmp_path, capsys, data, header, needle):
    psf = _psf_file(tmp_path / "psf.fits", data, header)
    capsys.readouterr()
    rc = main(["scan", "--source", "shapelets", "--method", "fast", str(telescope_image), "--lens-pix", "2.5", "-2.5", "--grid", "0.004", "0.012", "5",
               "--nmax", "4", "--psf", str(psf), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err, err


def test_psf_file_and_preset_together_are_refused(tmp_path, capsys):
    psf = _psf_file(tmp_path / "psf.fits", np.ones((5, 5)), {"PSFSCALE": 0.002})
    assert main(SIM + ["--psf", str(psf), "--out", str(tmp_path / "x.fits")]) == 2
    assert "not both" in capsys.readouterr().err


def test_lens_light_through_the_cli(tmp_path, capsys):
    """simulate --lens-flux writes a luminous lens; scan --lens-light point reports its
    flux in photons (JSON best.lens_flux / lens_flux_err) and the unbiased theta_E."""
    out = tmp_path / "bright.fits"
    assert main(SIM + ["--lens-flux", "2e4", "--out", str(out)]) == 0
    assert read_fits(out).meta["LENSFLUX"] == 2e4
    capsys.readouterr()
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(out), "--lens-pix", "2.5", "-2.5", "--grid", "0.004", "0.012", "5", "--nmax", "6",
                 "--beta", "0.02", "--lens-light", "point", "--json", "--no-progress"]) == 0
    best = json.loads(capsys.readouterr().out)["best"]
    assert abs(best["lens_flux"] - 2e4) < 3 * best["lens_flux_err"] and 500 < best["lens_flux_err"] < 3000
    assert abs(best["theta_e"] - 0.008) < 4 * best["sigma_laplace"]


def test_without_lens_light_the_flux_keys_are_null(telescope_image, capsys):
    capsys.readouterr()
    assert main(["scan", "--source", "shapelets", "--method", "fast", str(telescope_image), "--lens-pix", "2.5", "-2.5", "--grid", "0.004", "0.012", "3",
                 "--nmax", "3", "--beta", "0.02", "--json", "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["best"]["lens_flux"] is None and out["best"]["lens_flux_err"] is None and out["lens_light"] == "none"


@pytest.mark.parametrize("argv, needle", [
    (["--lens-light", "disc"], "invalid choice"),
])
def test_bad_lens_light_is_refused(telescope_image, capsys, argv, needle):
    rc = main(["scan", "--source", "shapelets", "--method", "fast", str(telescope_image), "--lens-pix", "2.5", "-2.5", "--grid", "0.004", "0.012", "3"] + argv)
    assert rc == 2 and needle in capsys.readouterr().err


def test_negative_lens_flux_is_refused(tmp_path, capsys):
    rc = main(SIM + ["--lens-flux", "-5", "--out", str(tmp_path / "x.fits")])
    assert rc == 2 and "lens-flux" in capsys.readouterr().err


MC = ["mc", "--theta-e", "0.008", "--npix", "21", "--photons", "3e6", "--nmax", "6", "--beta", "0.02",
      "--psf-preset", "airy", "--bracket", "0.003", "0.013", "--chunk", "4", "--no-progress"]


def test_mc_with_a_psf_is_unbiased_and_its_scatter_is_the_fit_error(telescope_image, tmp_path, capsys):
    """A campaign through the 30-m J-band PSF (images by the simulator's own route, fits by
    the convolved fast series): the MC scatter against the curvature error of one fit of
    the same configuration (the independent number), and no bias."""
    from nsmass.inference.fit import LensLikelihood
    from nsmass.model.shapelets import ShapeletBasis

    ck = tmp_path / "mc.npz"
    capsys.readouterr()
    assert main(MC + ["--realizations", "12", "--json", "--checkpoint", str(ck)]) == 0
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    assert out["method"] == "fast" and out["psf"].startswith("airy") and "WARNING" not in cap.err
    data = read_fits(telescope_image)
    sigma = LensLikelihood(data, ShapeletBasis(0.02, 6), (2.5, -2.5), method="direct").best_fit(
        0.003, 0.013, n_grid=8).sigma_laplace
    print(f"mc with PSF: median {out['median']:.5f}, std {out['std']:.5f}; one fit's sigma {sigma:.5f}")
    assert abs(out["bias_standard_errors"]) < 3
    assert out["std"] == pytest.approx(sigma, rel=0.5)  # 12 realisations: the std is known to ~20 %
    # the checkpoint knows its PSF: another wavelength is another campaign
    assert main(MC + ["--realizations", "12", "--checkpoint", str(ck), "--psf-wavelength", "2.2"]) == 2
    assert "different campaign" in capsys.readouterr().err


def test_mc_with_lens_light(capsys):
    """mc --lens-flux makes luminous lenses, --lens-light point fits them: unbiased, where
    the same images fitted dark come out low (measured: +0.5 % (0.5 se) lit, -24 % dark)."""
    args = MC + ["--realizations", "6", "--lens-flux", "2e4", "--json"]
    assert main(args + ["--lens-light", "point"]) == 0
    lit = json.loads(capsys.readouterr().out)
    assert main(args) == 0
    dark = json.loads(capsys.readouterr().out)
    assert lit["lens_light"] == "point" and lit["lens_flux_true"] == 2e4
    assert abs(lit["bias_standard_errors"]) < 3 and dark["bias"] < -0.1 * 0.008
