"""PSF presets against their analytic properties, the instrument operator against scipy
and against closed forms, pixel integration against a 10x10 brute force, and the pixel
response applied exactly once."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.signal import fftconvolve
from scipy.special import erf

from nsmass.errors import InputError
from nsmass.model.core.shapelets import shapelet_basis
from nsmass.model.design import lensed_design
from nsmass.model.pixels import PixelGrid
from nsmass.model.instrument import Instrument
from nsmass.model.psf import ARCSEC_PER_RAD, PSF
from nsmass.model.shapelets import ShapeletBasis

GRID = PixelGrid(21, 21, 0.004)


def _second_moment_sigma(psf):
    n = psf.size
    ax = (np.arange(n) - psf.half) * psf.scale
    xx, yy = np.meshgrid(ax, ax)
    return float(np.sqrt(np.sum(psf.kernel * (xx**2 + yy**2)) / 2))


def test_gaussian_preset_has_its_width_and_unit_sum():
    p = PSF.gaussian(0.01, 0.001)
    assert p.kernel.sum() == pytest.approx(1.0, abs=1e-12)
    # sigma^2 of the kernel = sigma_gauss^2 + cell^2/12 (each cell is integrated over)
    sig = 0.01 / np.sqrt(8 * np.log(2))
    assert _second_moment_sigma(p) == pytest.approx(np.sqrt(sig**2 + 0.001**2 / 12), rel=2e-3)
    assert p.fwhm() == pytest.approx(0.01, rel=0.05)


def test_airy_zero_and_encircled_energy():
    d, lam = 30.0, 1.25
    lod = lam * 1e-6 / d * ARCSEC_PER_RAD  # 8.6 mas: the brief's number
    assert lod == pytest.approx(0.0086, rel=0.01)
    assert PSF.airy_profile(1.2197 * lod, d, lam) < 1e-7  # first dark ring at 1.22 lambda/D
    p = PSF.airy(d, lam, 0.0005)
    n = p.size
    ax = (np.arange(n) - p.half) * p.scale
    r = np.hypot(*np.meshgrid(ax, ax))
    # encircled energy 1 - J0^2 - J1^2: 0.8378 inside the first dark ring (x = 3.8317), 0.9099
    # inside the second (x = 7.0156); their ratio does not depend on the kernel's extent
    ratio = p.kernel[r <= 1.2197 * lod].sum() / p.kernel[r <= 2.2331 * lod].sum()
    assert ratio == pytest.approx(0.8378 / 0.9099, rel=0.01)


def test_moffat_half_maximum_and_strehl_mix_peak():
    m = PSF.moffat(0.02, 3.0, 0.001)
    assert m.fwhm() == pytest.approx(0.02, rel=0.05)
    core = PSF.airy(30.0, 1.25, 0.001)
    mix = PSF.strehl_mix(core, 0.4, 0.06)
    # the peak of an AO PSF is the Strehl ratio times the diffraction peak (+ the faint halo)
    halo_peak = (0.001 / (0.06 / np.sqrt(8 * np.log(2)))) ** 2 / (2 * np.pi)
    assert mix.kernel.max() == pytest.approx(0.4 * core.kernel.max() + 0.6 * halo_peak, rel=0.02)


@pytest.mark.parametrize("kernel, scale, kind, match", [
    (np.ones((4, 4)), 0.002, "optical", "odd side"),
    (np.ones(5), 0.002, "optical", "2-D"),
    (np.ones((3, 3, 3)), 0.002, "optical", "2-D"),
    (np.full((3, 3), np.nan), 0.002, "optical", "non-finite"),
    (-np.ones((3, 3)), 0.002, "optical", "positive sum"),
    (np.ones((3, 3)), 0.0, "optical", "PSFSCALE"),
    (np.ones((3, 3)), 0.002, "airy", "PSFTYPE"),
])
def test_bad_psfs_are_refused(kernel, scale, kind, match):
    with pytest.raises(InputError, match=match):
        PSF(kernel, scale, kind)


def test_sampling_and_size_checks():
    with pytest.raises(InputError, match="not the image pixel scale"):
        Instrument(GRID, PSF.gaussian(0.01, 0.0015))
    with pytest.raises(InputError, match="effective PSF"):
        Instrument(GRID, PSF(PSF.gaussian(0.01, 0.002).kernel, 0.002, "effective"))
    with pytest.raises(InputError, match="below one"):
        Instrument(GRID, PSF.gaussian(0.0005, 0.002))
    with pytest.raises(InputError, match="exceeds the"):
        Instrument(GRID, PSF.gaussian(0.2, 0.004))


def test_psfs_and_instruments_are_equal_by_value():
    """Two builds of one preset are one PSF (the caches of compiled builders key on it); a
    kernel differing in one pixel, another sampling, kind or name is another."""
    a, b = PSF.airy(30.0, 1.25, 0.002), PSF.airy(30.0, 1.25, 0.002)
    assert a is not b and a == b and hash(a) == hash(b) and len({a, b}) == 1
    k = a.kernel.copy()
    k[0, 0] += 1e-12
    assert PSF(k, 0.002, name=a.name) != a
    assert PSF.airy(30.0, 2.2, 0.002) != a and PSF(a.kernel, 0.002, name="other") != a
    assert PSF(a.kernel, 0.004, "effective", a.name) != PSF(a.kernel, 0.004, "optical", a.name)
    assert Instrument(GRID, a) == Instrument(GRID, b) and hash(Instrument(GRID, a)) == hash(Instrument(GRID, b))
    assert Instrument(GRID, a) != Instrument(GRID, a, supersample=4) and Instrument(GRID, a) != Instrument(GRID)
    assert Instrument(GRID, a) != Instrument(PixelGrid(GRID.nx + 2, GRID.ny, GRID.pixscale), a)


def test_convolution_matches_scipy():
    psf = PSF.moffat(0.012, 2.5, 0.002)
    inst = Instrument(GRID, psf)
    rng = np.random.default_rng(0)
    v = rng.normal(size=(inst.sub_shape[0], inst.sub_shape[1]))
    got = np.asarray(inst.convolve(jnp.asarray(v)))
    np.testing.assert_allclose(got, fftconvolve(v, psf.kernel, mode="same"), atol=1e-12)


@pytest.mark.parametrize("grid, scale, supersample", [(PixelGrid(13, 9, 0.004), 0.002, 2),
                                                      (PixelGrid(11, 11, 0.004), 0.002, 4),
                                                      (PixelGrid(9, 12, 0.004), 0.004 / 3, 3)])
def test_operator_is_scipys_whole_convolution_binned_and_cropped(grid, scale, supersample):
    """``apply`` convolves on a circular FFT just larger than the padded field (not field +
    kernel) and bins in Fourier space: on the box it must equal scipy's whole linear
    convolution of the padded sub-pixels, then the m x m and pixel block means and the crop --
    a PSF whose halo reaches the pad's edge (radius ~ pad), random sky, rectangular fields,
    2 and 3 PSF cells per pixel, the sky sub-sampled below the PSF's cells."""
    psf = PSF.moffat(0.012, 2.5, scale, half=round(0.05 / scale))  # 0.05": 14 pixels of pad
    inst = Instrument(grid, psf, supersample=supersample)
    k = round(0.004 / scale)
    m, p = supersample // k, inst.pad
    v = np.random.default_rng(1).normal(size=inst.sub_shape)
    cells = v.reshape(v.shape[0] // m, m, v.shape[1] // m, m).mean(axis=(1, 3))
    full = fftconvolve(cells, psf.kernel, mode="same")
    want = full.reshape(full.shape[0] // k, k, full.shape[1] // k, k).mean(axis=(1, 3))[p:-p, p:-p]
    got = np.asarray(inst.apply(jnp.asarray(v)))
    assert got.shape == (grid.ny, grid.nx)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_gaussian_shapelet_through_a_gaussian_psf_is_the_analytic_gaussian():
    """B_00 of scale beta convolved with a Gaussian of sigma, integrated over pixels:
    a Gaussian of sigma_t^2 = beta^2 + sigma^2 integrated over each pixel (erf)."""
    beta, fwhm = 0.01, 0.012
    sig = fwhm / np.sqrt(8 * np.log(2))
    inst = Instrument(GRID, PSF.gaussian(fwhm, 0.001))
    xs, ys = inst.sub_coordinates()
    b00 = np.asarray(shapelet_basis(jnp.asarray(xs), jnp.asarray(ys), beta, np.array([0]), np.array([0]), 0))[..., 0]
    got = np.asarray(inst.apply(jnp.asarray(b00)))
    # analytic: B_00 = exp(-r^2/2beta^2)/(beta sqrt(pi)); total flux 2 sqrt(pi) beta
    st = np.sqrt(beta**2 + sig**2 + 0.001**2 / 12)  # + the kernel cells' own integration
    x, y = GRID.axes()
    h = GRID.pixscale / 2

    def box(u):
        return 0.5 * (erf((u + h) / (np.sqrt(2) * st)) - erf((u - h) / (np.sqrt(2) * st))) / GRID.pixscale

    want = 2 * np.sqrt(np.pi) * beta * np.outer(box(y), box(x))
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-3 * want.max())


def _hermite_function_through_a_gaussian(n, u, beta, sig):
    """Closed form of [H_n(x/beta) exp(-x^2/2beta^2)] (x) N(0, sig^2) (Refregier & Bacon 2003,
    Sect. 2.3; from the generating function exp(2ut - t^2)): with gamma^2 = beta^2 + sig^2,
    (beta/gamma) exp(-x^2/2gamma^2) sum_k n!/(k!(n-2k)!) (sig/gamma)^2k (beta/gamma)^(n-2k) H_(n-2k)(x/gamma)."""
    from math import factorial

    from numpy.polynomial.hermite import hermval

    g = np.hypot(beta, sig)
    out = np.zeros_like(u)
    for k in range(n // 2 + 1):
        m = n - 2 * k
        c = np.zeros(m + 1)
        c[m] = 1.0
        out += factorial(n) / (factorial(k) * factorial(m)) * (sig / g) ** (2 * k) * (beta / g) ** m * hermval(u / g, c)
    return beta / g * np.exp(-u**2 / (2 * g**2)) * out


@pytest.mark.parametrize("n1, n2", [(2, 1), (3, 3), (0, 5)])
def test_higher_order_shapelets_through_a_gaussian_psf_match_refregier_bacon(n1, n2):
    """Shapelets of order up to 6 convolved with a Gaussian PSF and integrated over pixels
    against the analytic convolution of Hermite functions (Refregier & Bacon 2003), each
    pixel integrated by 8-point Gauss-Legendre quadrature -- independent of nsmass's
    Hermite recurrence and of its FFT.  Measured: 1.7-2.6e-3 of the peak with 1-mas PSF
    cells, falling as the cell size squared (sampling at the cell scale is second order)."""
    from math import factorial

    beta, fwhm = 0.008, 0.012
    node, wt = np.polynomial.legendre.leggauss(8)
    h = GRID.pixscale / 2
    x, y = GRID.axes()

    def through(inst):
        xs, ys = inst.sub_coordinates()
        b = shapelet_basis(jnp.asarray(xs), jnp.asarray(ys), beta, np.array([n1]), np.array([n2]), max(n1, n2))
        return np.asarray(inst.apply(b[..., 0]))

    def analytic(cell):
        sig = np.sqrt((fwhm / np.sqrt(8 * np.log(2)))**2 + cell**2 / 12)  # + the kernel cells' own integration

        def pixel_mean(n, centres):  # 1-D factor beta^-1/2 [2^n sqrt(pi) n!]^-1/2 H_n e^{-x^2/2beta^2}, averaged
            u = centres[:, None] + h * node[None, :]
            norm = np.sqrt(2.0**n * np.sqrt(np.pi) * factorial(n) * beta)
            return 0.5 * (_hermite_function_through_a_gaussian(n, u, beta, sig) / norm * wt).sum(axis=1)

        return np.outer(pixel_mean(n2, y), pixel_mean(n1, x))

    err = {}
    for cell in (0.001, 0.0005):
        want = analytic(cell)
        err[cell] = np.abs(through(Instrument(GRID, PSF.gaussian(fwhm, cell))) - want).max() / np.abs(want).max()
    print(f"({n1}, {n2}): max |nsmass - analytic| = {err[0.001]:.2e} (1-mas cells), {err[0.0005]:.2e} (0.5 mas)")
    assert err[0.001] < 3e-3
    assert err[0.0005] < 0.35 * err[0.001]  # converges to the closed form at second order
    # and the convolution is not a no-op at this scale: the bare pixel-averaged shapelet is far off
    want = analytic(0.001)
    assert np.abs(through(Instrument(GRID, None, supersample=4)) - want).max() > 0.1 * np.abs(want).max()


def test_design_columns_through_the_telescope_in_blocks_are_the_whole_design():
    """The model design sent through the PSF in blocks of columns (``through_instrument``: 4
    at a time, the last block padded) is the design of every column at once -- the lensed
    basis of ``lensed_design`` on the sub-pixels through ``Instrument.apply`` -- to rounding
    (~1e3 ulp of the largest entry: each column's FFTs are its own, only their batch differs)."""
    from nsmass.model.design import lensed_columns, through_instrument

    basis = ShapeletBasis(0.012, 3)  # 16 columns: 4 blocks; 3 and 5 leave a padded last block
    inst = Instrument(PixelGrid(9, 9, 0.004), PSF.gaussian(0.008, 0.004 / 3))
    xs, ys = (jnp.asarray(v) for v in inst.sub_coordinates())
    zx, zy = 0.006, -0.002
    Ls = lensed_design(xs.ravel(), ys.ravel(), basis, zx, zy, 0.008)
    whole = np.asarray(inst.apply(Ls.T.reshape((basis.size,) + inst.sub_shape))).reshape(basis.size, -1).T
    from nsmass.model.core.lens import deflect

    px, py, at = deflect(xs, ys, zx, zy, 0.008**2)
    cols = lensed_columns(px, py, at, basis.beta, *basis.indices, basis.n_max)
    atol = 1e3 * np.finfo(float).eps * np.abs(whole).max()
    for chunk in (3, 4, 5):
        got = np.asarray(through_instrument(inst, cols, basis.size, chunk=chunk, block_bytes=0))
        np.testing.assert_allclose(got, whole, rtol=0, atol=atol)
    np.testing.assert_allclose(np.asarray(through_instrument(inst, cols, basis.size)), whole, rtol=0, atol=atol)


def test_pixel_integration_against_a_10x10_brute_force():
    """The lensed basis near the lens varies fastest: uniform 5x5 sub-sampling against a
    10x10 brute-force pixel average (stated accuracy: 3 % of the image's peak at
    theta_E = 0.006", lens (2.5, -2.5) on 4 mas pixels, measured 2.7 %; point sampling: 21 %)."""
    basis = ShapeletBasis(0.02, 6)
    coef = np.random.default_rng(1).normal(size=basis.size)
    zx, zy = 2.5 * 0.004, -2.5 * 0.004

    def image(s):
        inst = Instrument(GRID, None, supersample=s)
        xs, ys = inst.sub_coordinates()
        L = lensed_design(jnp.asarray(xs), jnp.asarray(ys), basis, zx, zy, 0.006)
        return np.asarray(inst.apply(jnp.asarray(np.asarray(L) @ coef)))

    brute, five, one = image(10), image(5), image(1)
    err5 = np.abs(five - brute).max() / np.abs(brute).max()
    err1 = np.abs(one - brute).max() / np.abs(brute).max()
    print(f"pixel integration vs 10x10: 5x5 {err5:.4f}, point sampling {err1:.4f} of the peak")
    assert err5 < 0.03
    assert err5 < 0.5 * err1  # and sub-sampling is what buys it


def test_pixel_response_is_applied_exactly_once():
    """An effective PSF = optical PSF convolved with the pixel box, sampled at pixel
    centres. Fitting with it (sky point-sampled) or with the optical PSF (sky integrated
    over pixels) gives the same image; applying the box twice does not."""
    k = 5  # odd: the pixel box is centred on a PSF cell
    optical = PSF.gaussian(0.010, GRID.pixscale / k)
    # build the ePSF: optical (x) box of one pixel, then sample every k-th cell
    box = np.ones((k, k)) / k**2
    fine = fftconvolve(np.pad(optical.kernel, k), box, mode="same")
    c = fine.shape[0] // 2
    n_half = (c // k)
    epsf_kernel = fine[c - n_half * k: c + n_half * k + 1: k, c - n_half * k: c + n_half * k + 1: k]
    epsf = PSF(epsf_kernel, GRID.pixscale, "effective")
    beta = 0.012

    def through(inst):
        xs, ys = inst.sub_coordinates()
        v = np.asarray(shapelet_basis(jnp.asarray(xs), jnp.asarray(ys), beta, np.array([2]), np.array([1]), 2))[..., 0]
        return np.asarray(inst.apply(jnp.asarray(v)))

    a = through(Instrument(GRID, optical))
    b = through(Instrument(GRID, epsf))
    # the known bug: the ePSF treated as optical, with the sky integrated over pixels again
    doubled = through(Instrument(GRID, PSF(epsf_kernel, GRID.pixscale, "optical"), supersample=k))
    peak = np.abs(a).max()
    assert np.abs(a - b).max() < 0.01 * peak
    assert np.abs(doubled - b).max() > 3 * np.abs(a - b).max()


def _airy_pixel_image(grid, x0, y0, sub=10):
    """Brute force: the analytic Airy profile integrated over each pixel on sub x sub
    points, normalised to the flux the 6 lambda/D kernel holds."""
    xs, ys = grid.axes()
    off = ((np.arange(sub) + 0.5) / sub - 0.5) * grid.pixscale
    xx, yy = np.meshgrid((xs[:, None] + off).ravel(), (ys[:, None] + off).ravel())
    img = PSF.airy_profile(np.hypot(xx - x0, yy - y0), 30.0, 1.25)
    return img.reshape(grid.ny, sub, grid.nx, sub).mean(axis=(1, 3))


@pytest.mark.parametrize("x0, y0", [(0.0105, -0.0093), (-0.002, 0.006)])
def test_point_source_is_the_shifted_psf_integrated_over_pixels(x0, y0):
    """The lens's light: a Fourier-shifted 2-mas Airy kernel + pixel response against the
    analytic profile integrated over pixels at the same off-grid position."""
    inst = Instrument(GRID, PSF.airy(30.0, 1.25, GRID.pixscale / 2))
    img = np.asarray(inst.point_source(x0, y0))
    ref = _airy_pixel_image(GRID, x0, y0)
    # the kernel stops at 6 lambda/D (99.8 % of the light inside this field): compare shapes
    ref *= img.sum() / ref.sum()
    assert 0.985 < img.sum() <= 1.0  # the rest falls outside the 84-mas field
    assert np.abs(img - ref).max() < 0.006 * img.max()
    # and centred where asked: the centre of the core (3x3 pixels) is the reference's
    j, i = np.unravel_index(np.argmax(ref), ref.shape)
    xx, yy = GRID.coordinates()
    core = (slice(j - 1, j + 2), slice(i - 1, i + 2))
    for c in (xx, yy):
        assert np.sum(img[core] * c[core]) / img[core].sum() == pytest.approx(
            np.sum(ref[core] * c[core]) / ref[core].sum(), abs=4e-5)


def test_point_source_without_a_psf_fills_its_pixel():
    inst = Instrument(GRID)
    one = np.asarray(inst.point_source(0.0011, -0.0009))  # (0.275, -0.225) pixels: inside the central pixel
    assert one.sum() == 1.0 and one[10, 10] == 1.0
    corner = np.asarray(inst.point_source(0.01, -0.01))  # the paper's lens: (2.5, -2.5) pixels, a pixel corner
    assert corner.sum() == pytest.approx(1.0) and np.sort(corner.ravel())[-4:].tolist() == [0.25] * 4
    assert corner[7, 12] == corner[7, 13] == corner[8, 12] == corner[8, 13] == 0.25


def test_simulator_point_source_agrees_with_the_fit_operator():
    """Two independent routes to the lens's light: the simulator's bilinear deposit on 6x6
    sub-pixels + scipy FFT with a 0.67-mas Airy, and the fit's Fourier shift of a 2-mas kernel."""
    from nsmass.model.simulate import SimulationConfig, _point_counts

    cfg = SimulationConfig(theta_e=0.008, lens_pix=(2.62, -1.37), grid=GRID, supersample=6)
    sim = _point_counts(cfg, lambda s: PSF.airy(30.0, 1.25, s))
    fit = np.asarray(Instrument(GRID, PSF.airy(30.0, 1.25, GRID.pixscale / 2)).point_source(*cfg.lens_arcsec))
    assert sim.sum() == pytest.approx(fit.sum(), abs=2e-3)
    assert np.abs(sim - fit).max() < 0.01 * fit.max()


def test_hcipy_propagation_of_a_circular_pupil_is_the_airy_preset():
    """The route of the TMT preset (hcipy's Fraunhofer propagation onto nsmass's kernel
    sub-grid) with a plain 30-m circular pupil against the analytic Airy preset: the same
    kernel, so the focal-plane scale, centre and cell integration are right."""
    hc = pytest.importorskip("hcipy", reason="hcipy (the optional 'psf' extra) drives the TMT preset")
    from nsmass.model import psf as psf_mod

    ref = PSF.airy(30.0, 1.25, 0.002)
    grid = hc.make_pupil_grid(512, 30.6)
    circ = hc.evaluate_supersampled(hc.make_circular_aperture(30.0), grid, 4)
    saved = psf_mod._tmt_pupil
    try:
        psf_mod._tmt_pupil = lambda pixels: (grid, circ)
        got = PSF.tmt(1.25, 0.002, half=ref.half)
    finally:
        psf_mod._tmt_pupil = saved
    assert got.kernel.shape == ref.kernel.shape
    assert np.abs(got.kernel - ref.kernel).max() < 5e-3 * ref.kernel.max()


def test_tmt_segmented_pupil_psf_has_a_30m_diffraction_core():
    """hcipy's TMT pupil (492 segments, obscuration, spiders): the core is a 30-m Airy's
    (FWHM within 3 %), with less light in it (the obscuration and spiders feed the rings)."""
    pytest.importorskip("hcipy", reason="hcipy (the optional 'psf' extra) drives the TMT preset")
    tmt, airy = PSF.tmt(1.25, 0.002), PSF.airy(30.0, 1.25, 0.002)
    assert tmt.kernel.shape == airy.kernel.shape and tmt.kind == "optical"

    def half_width(p):  # the half-maximum crossing of the central row, linearly interpolated
        row = p.kernel[p.half, p.half:] / p.kernel.max()
        i = int(np.argmax(row < 0.5))
        return (i - 1 + (row[i - 1] - 0.5) / (row[i - 1] - row[i])) * p.scale

    print(f"FWHM along x: TMT {2e3 * half_width(tmt):.2f} mas, 30-m Airy {2e3 * half_width(airy):.2f} mas")
    assert half_width(tmt) == pytest.approx(half_width(airy), rel=0.03)
    assert 0.6 < tmt.kernel.max() / airy.kernel.max() < 0.98
    inst = Instrument(GRID, tmt)  # usable by the fit as any optical PSF
    assert inst.supersample == 2
