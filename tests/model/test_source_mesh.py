"""The pixelated source plane's mesh (nsmass.model.source_mesh).

References written here by hand, not shared with the module: the regularisation forms as
explicit sums over a tiny mesh's edges listed by eye, the point-lens mapping written out,
and scipy's LinearNDInterpolator (its own barycentric interpolation) for the mesh function."""

import numpy as np
import pytest
from scipy.interpolate import LinearNDInterpolator

from nsmass.errors import InputError
from nsmass.model.pixels import PixelGrid
from nsmass.model.source_mesh import SourceMesh, curvature_form, gradient_form

# a unit square's corners and its centre: Delaunay gives the 4 sides and the 4 spokes
SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.5, 0.5]])
SQUARE_EDGES = {(0, 1), (0, 2), (1, 3), (2, 3), (0, 4), (1, 4), (2, 4), (3, 4)}
NEIGHBOURS = {0: (1, 2, 4), 1: (0, 3, 4), 2: (0, 3, 4), 3: (1, 2, 4), 4: (0, 1, 2, 3)}


def test_the_mesh_finds_the_squares_edges():
    mesh = SourceMesh(SQUARE, 0.01, (0.0, 0.0), 1)
    assert {tuple(e) for e in mesh.edges()} == SQUARE_EDGES


@pytest.mark.parametrize("seed", [0, 1])
def test_gradient_and_curvature_forms_equal_their_sums(seed):
    """s'Rs of the gradient form = sum over the 8 edges of (s_i - s_j)^2; of the curvature
    form = sum over vertices of (s_i - mean of its neighbours)^2 (to 1e-12)."""
    s = np.random.default_rng(seed).normal(size=5)
    mesh = SourceMesh(SQUARE, 0.01, (0.0, 0.0), 1)
    grad = sum((s[i] - s[j]) ** 2 for i, j in SQUARE_EDGES)
    curv = sum((s[i] - np.mean([s[j] for j in nb])) ** 2 for i, nb in NEIGHBOURS.items())
    assert s @ mesh.regularisation("gradient") @ s == pytest.approx(grad, rel=1e-12)
    assert s @ mesh.regularisation("curvature") @ s == pytest.approx(curv, rel=1e-12)
    edges = np.array(sorted(SQUARE_EDGES))
    assert np.allclose(gradient_form(5, edges) @ np.ones(5), 0)  # (a constant costs nothing)
    assert np.allclose(curvature_form(5, edges) @ np.ones(5), 0)


def test_the_mesh_function_is_scipys_linear_interpolant():
    """Barycentric interpolation on the traced mesh equals scipy's LinearNDInterpolator of the
    same vertices (0 outside the hull), to 1e-12."""
    g = PixelGrid(15, 15, 0.004)
    mesh = SourceMesh.from_pixels(g, 0.006, -0.002, 0.008, pad=3, stride=2)
    rng = np.random.default_rng(2)
    vals = rng.normal(size=mesh.size)
    p = rng.uniform(-0.05, 0.05, size=(500, 2))
    ref = LinearNDInterpolator(mesh.vertices, vals, fill_value=0.0)(p)
    assert np.allclose(mesh.interpolate(vals, p[:, 0], p[:, 1]), ref, atol=1e-12)


def test_traced_vertices_are_the_pixels_mapped_by_the_point_lens():
    """Every vertex but the 4 corners is a pixel centre theta mapped to
    theta - theta_E^2 (theta - z)/|theta - z|^2 (written out here), none from inside the ring;
    every ray from outside the ring at half, once and twice the pilot theta_E lands in the hull."""
    g = PixelGrid(11, 11, 0.004)
    z, te = np.array([0.002, -0.006]), 0.008
    mesh = SourceMesh.from_pixels(g, *z, te, pad=2, stride=2, near_radius=3)
    ax = (np.arange(-2, 13) - 5) * 0.004
    X, Y = np.meshgrid(ax, ax)
    th = np.column_stack([X.ravel(), Y.ravel()])
    d = th - z
    mapped = th - te**2 * d / np.sum(d * d, axis=1, keepdims=True)
    outside = np.hypot(*d.T) > te
    v = mesh.vertices[:-4]  # (the last 4: the padded field's corners, untraced)
    dist = np.min(np.hypot(v[:, None, 0] - mapped[None, :, 0], v[:, None, 1] - mapped[None, :, 1]), axis=1)
    assert np.all(dist < 1e-15)
    nearest = np.argmin(np.hypot(v[:, None, 0] - mapped[None, :, 0], v[:, None, 1] - mapped[None, :, 1]), axis=1)
    assert np.all(outside[nearest])
    for t in (0.5 * te, te, 2 * te):  # every ray from outside the ring, sub-pixels of the padded field
        sub = (np.arange(-2 * 4, 13 * 4) + 0.5) / 4 - 0.5 - 5
        SX, SY = np.meshgrid(sub * 0.004, sub * 0.004)
        d = np.column_stack([SX.ravel(), SY.ravel()]) - z
        r2 = np.sum(d * d, axis=1)
        ph = z + d * (1 - t**2 / r2)[:, None]
        assert np.all(mesh.locate(ph[r2 > t**2, 0], ph[r2 > t**2, 1])[3])


def test_bad_meshes_are_refused():
    g = PixelGrid(11, 11, 0.004)
    with pytest.raises(InputError, match="pilot theta_E"):
        SourceMesh.from_pixels(g, 0.002, 0.002, -0.001)
    with pytest.raises(InputError, match="stride"):
        SourceMesh.from_pixels(g, 0.002, 0.002, 0.005, stride=0)
    with pytest.raises(InputError, match="regularisation"):
        SourceMesh(SQUARE, 0.01, (0.0, 0.0), 1).regularisation("laplace")
