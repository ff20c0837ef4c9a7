"""The local source grid: cubic B-splines against scipy's, the Matérn-3/2 correlation
against its closed form."""

import math

import numpy as np
import pytest
from scipy.interpolate import BSpline

from nsmass.errors import InputError
from nsmass.model.source_grid import NodeGrid, bspline3, matern32


def test_bspline3_is_scipys_cubic_basis_element():
    """scipy's cardinal cubic B-spline on knots -2..2, to 1e-14."""
    t = np.linspace(-2.5, 2.5, 1001)
    ref = np.nan_to_num(BSpline.basis_element([-2, -1, 0, 1, 2], extrapolate=False)(t))
    np.testing.assert_allclose(np.asarray(bspline3(t)), ref, atol=1e-14)


def test_the_grid_reproduces_constants_and_lines_inside_it():
    """Cubic B-splines reproduce polynomials up to degree 3: weights 1 give 1, weights x_k give x
    wherever four nodes cover the point (the patch's interior)."""
    g = NodeGrid(0.01, -0.02, 0.004, 9)
    x, y = np.meshgrid(np.linspace(-0.008, 0.008, 7) + g.cx, np.linspace(-0.008, 0.008, 5) + g.cy)
    B = np.asarray(g.evaluate(x, y))
    nx, ny = g.nodes()
    np.testing.assert_allclose(B.sum(-1), 1.0, atol=1e-13)
    np.testing.assert_allclose(B @ nx, x, atol=1e-15)
    np.testing.assert_allclose(B @ ny, y, atol=1e-15)


def test_matern32_closed_form_and_a_positive_definite_grid():
    """R(0) = 1, R(ell) = (1 + sqrt3) e^-sqrt3 = 0.48335; the grid's matrix is positive definite."""
    assert matern32(0.0, 0.01) == 1.0
    assert float(matern32(0.01, 0.01)) == pytest.approx((1 + math.sqrt(3)) * math.exp(-math.sqrt(3)), rel=1e-14)
    R = NodeGrid.around(0.0, 0.0, 0.012, 0.004).correlation(0.006)
    assert np.linalg.eigvalsh(R).min() > 0


def test_bad_grids_are_refused():
    with pytest.raises(InputError, match="spacing"):
        NodeGrid(0.0, 0.0, 0.0, 5)
    with pytest.raises(InputError, match="radius"):
        NodeGrid.around(0.0, 0.0, -1.0, 0.004)
