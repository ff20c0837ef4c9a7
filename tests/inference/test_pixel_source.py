"""theta_E with a pixelated source plane (nsmass.inference.pixel_source).

Independent references: the Gaussian marginal density of the data by scipy, with the design
built here from scipy's LinearNDInterpolator and the point-lens mapping written out (no
nsmass code in the reference), and images rendered by lenstronomy."""

import numpy as np
import pytest
from scipy.interpolate import LinearNDInterpolator
from scipy.stats import multivariate_normal

from nsmass.errors import InputError, MemoryBudgetError
from nsmass.inference.pixel_source import MeshSystem, fit_pixels, mesh_normal
from nsmass.inference.source import _source_setup
from nsmass.model.pixels import PixelGrid
from nsmass.model.source_mesh import SourceMesh
from nsmass.observation.exposure import ImageData

PIX = 0.004


def _dense_design(mesh, grid, z, theta_e):
    """(N_pix, K): each vertex's unit function at the traced pixel centres, by scipy."""
    x, y = (v.ravel() for v in grid.coordinates())
    d = np.column_stack([x, y]) - z
    ph = np.column_stack([x, y]) - theta_e**2 * d / np.sum(d * d, axis=1, keepdims=True)
    eye = np.eye(mesh.size)
    return np.column_stack([LinearNDInterpolator(mesh.vertices, eye[k], fill_value=0.0)(ph)
                            for k in range(mesh.size)])


@pytest.mark.parametrize("form", ["gradient", "curvature"])
def test_pixel_evidence_is_the_gaussian_marginal_density(form):
    """-2 ln Z (+ ln det N + N ln 2 pi) of an 11 x 11 image with a mesh source, prior
    precision lambda_r R + lambda_0 I, equals -2 log N(d; 0, N + L Lambda^-1 L') from scipy
    with L built by scipy's interpolator, to 1e-9; and its gradient in the two log
    hyperparameters is the finite difference's."""
    rng = np.random.default_rng(3)
    var = rng.uniform(50.0, 150.0, (11, 11))
    img = rng.normal(size=(11, 11)) * 20 + 30
    data = ImageData(img, var, PIX)
    lens_pix, te = (1.3, -0.6), 0.006
    z = np.array(lens_pix) * PIX
    mesh = SourceMesh.from_pixels(data.grid, *z, te, stride=2, near_radius=2)
    inst, args, point = _source_setup(data, lens_pix, None, None)
    A, P, dWd = mesh_normal(mesh, inst, args, point, 0.0065)
    L = _dense_design(mesh, data.grid, z, 0.0065)
    w = 1.0 / var.ravel()
    assert np.allclose(A, L.T @ (w[:, None] * L), rtol=1e-10, atol=1e-14)
    U, D = np.linalg.eigh(mesh.regularisation(form))[::-1]
    s = MeshSystem.build(A, P, dWd, U, D)
    x = np.array([0.3, -9.0])
    v, g = s.neg2lnz(x)
    lam = s.scale_r * np.exp(x[0]) * mesh.regularisation(form) + s.scale_0 * np.exp(x[1]) * np.eye(mesh.size)
    ref = -2 * multivariate_normal(np.zeros(121), np.diag(var.ravel()) + L @ np.linalg.inv(lam) @ L.T).logpdf(
        img.ravel())
    assert v + np.sum(np.log(var)) + 121 * np.log(2 * np.pi) == pytest.approx(ref, rel=1e-9)
    h = 1e-5
    fd = [(s.neg2lnz(x + h * e)[0] - s.neg2lnz(x - h * e)[0]) / (2 * h) for e in np.eye(2)]
    assert np.allclose(g, fd, rtol=1e-5, atol=1e-6)


def test_bad_pixel_source_input_is_refused():
    data = ImageData(np.ones((11, 11)), np.ones((11, 11)), PIX)
    with pytest.raises(InputError, match="regularisation range"):
        fit_pixels(data, (0.5, 0.5), (0.004, 0.01), strength_bounds=(10.0, 1.0))
    with pytest.raises(InputError, match="regularisation range"):
        fit_pixels(data, (0.5, 0.5), (0.004, 0.01), strength_bounds=(1.0, 1.0))
    with pytest.raises(InputError, match="outside"):
        fit_pixels(data, (9.5, 0.5), (0.004, 0.01))
    with pytest.raises(MemoryBudgetError, match="--mesh-stride"):
        fit_pixels(data, (0.5, 0.5), (0.004, 0.01), budget=1000)


def test_a_source_in_the_mesh_rendered_by_lenstronomy_returns_theta_e():
    """A mesh function (a blob and a knot beside the lens, on the mesh fit_pixels builds),
    sampled on a 0.25-mas stamp, lensed by lenstronomy through a Gaussian PSF (padded field,
    4 x 4 sub-pixels, the whole kernel at the sub-pixel scale), noise-free at high S/N: theta_E
    comes back within 1e-5 arcsec (0.1 %).  (Bilinear interpolation of the stamp departs from
    the mesh function only in the cells that straddle a mesh edge.)"""
    from nsmass.model.psf import PSF
    from nsmass.model.instrument import Instrument
    from nsmass.studies.render import render_lensed, stamp_source

    n, lens_pix, te = 21, (1.3, -0.7), 0.008
    psf = PSF.gaussian(0.008, PIX / 4)
    grid = PixelGrid(n, n, PIX)
    z = np.array(lens_pix) * PIX
    mesh = SourceMesh.from_pixels(grid, *z, pad=Instrument(grid, psf).pad)
    vx, vy = mesh.vertices.T
    values = np.exp(-0.5 * (vx**2 + vy**2) / 0.012**2) + 0.5 * np.exp(
        -0.5 * ((vx - 0.009) ** 2 + (vy + 0.001) ** 2) / 0.004**2)
    h, m = 0.00025, 481
    ax = (np.arange(m) - (m - 1) / 2) * h
    X, Y = np.meshgrid(ax, ax)
    stamp = mesh.interpolate(values, X, Y)
    img = render_lensed(stamp_source(stamp, m * h), te, z, npix=n, pixscale=PIX, kernel=psf.kernel, supersample=4)
    img *= 1e4 / img.max()
    data = ImageData(img, np.full((n, n), 1.0), PIX, psf=psf)  # (S/N 1e4 per pixel at the peak: a narrow well)
    f = fit_pixels(data, lens_pix, (0.004, 0.012))
    assert f.mesh.size == mesh.size and np.array_equal(f.mesh.vertices, mesh.vertices)
    assert abs(f.theta_e - te) < 1e-5
