"""2-D shapelets: set sizes, orthonormality over the plane, and a source whose
coefficients are known analytically."""

import numpy as np
import pytest

from nsmass.errors import InputError
from nsmass.model.shapelets import ShapeletBasis, basis_indices, n_coefficients


def test_set_sizes_match_paper_and_lenstronomy():
    assert n_coefficients(21, "square") == 484 == len(basis_indices(21, "square")[0])  # paper: 22 x 22
    assert n_coefficients(21, "triangular") == 253 == len(basis_indices(21, "triangular")[0])
    n1, n2 = basis_indices(5, "triangular")
    assert np.all(n1 + n2 <= 5)


@pytest.mark.parametrize("kind", ["square", "triangular"])
def test_orthonormal_over_the_plane(kind):
    b = ShapeletBasis(0.03, 6, kind, cx=0.004, cy=-0.002)
    ax = np.linspace(-0.4, 0.4, 801)
    h = ax[1] - ax[0]
    x, y = np.meshgrid(ax, ax)
    B = np.asarray(b.evaluate(x, y)).reshape(-1, b.size)
    gram = B.T @ B * h * h
    np.testing.assert_allclose(gram, np.eye(b.size), atol=1e-10)


def test_gaussian_source_has_one_coefficient():
    """A circular Gaussian of width beta is B_00 exactly: B_00 = exp(-r^2/2beta^2)/(beta sqrt(pi))."""
    beta = 0.02
    b = ShapeletBasis(beta, 4)
    ax = np.linspace(-0.2, 0.2, 401)
    h = ax[1] - ax[0]
    x, y = np.meshgrid(ax, ax)
    img = np.exp(-(x**2 + y**2) / (2 * beta**2))
    B = np.asarray(b.evaluate(x, y)).reshape(-1, b.size)
    coef = B.T @ img.ravel() * h * h
    assert coef[0] == pytest.approx(beta * np.sqrt(np.pi), rel=1e-10)
    np.testing.assert_allclose(coef[1:], 0, atol=1e-12)


@pytest.mark.parametrize("kw,match", [({"beta": 0.0, "n_max": 3}, "beta"), ({"beta": -1, "n_max": 3}, "beta"),
                                      ({"beta": 0.03, "n_max": -1}, "n_max"),
                                      ({"beta": 0.03, "n_max": 3, "kind": "hex"}, "kind")])
def test_bad_basis_rejected(kw, match):
    with pytest.raises(InputError, match=match):
        ShapeletBasis(**kw)
