r"""A pixelated source plane: a Delaunay mesh of traced image pixels, linear in its vertices.

The source's surface brightness is the piecewise-linear interpolant of its values ``s_k`` at
the vertices of a Delaunay triangulation in the source plane (barycentric weights inside each
triangle, zero outside the mesh).  The vertices are image-plane pixel centres (one per pixel
near the lens, sparser away from it), optionally traced through the point lens at a pilot
theta_E as PyAutoLens builds its meshes: the mesh follows the data and holds the galaxy's
structure wherever the data resolve it -- or untraced, the pixel centres themselves (a weak
lens barely moves the source plane from the image plane; measured, this is the better of the
two: :mod:`~nsmass.inference.pixel_source`).  The mesh is then *fixed*; at another theta_E only
the sub-pixels' traced positions, hence the barycentric weights, move, so the image is
continuous in theta_E (and differentiable within a triangle).

The prior is a proper Gaussian, precision ``Lambda = lambda_r R + lambda_0 I`` with ``R`` a
regularisation form on the mesh's graph (Suyu et al. 2006):

* ``gradient``: ``s' R s = sum over Delaunay edges (i, j) of (s_i - s_j)^2`` (R the graph Laplacian);
* ``curvature``: ``s' R s = sum_i (s_i - mean of i's neighbours)^2`` (R = L'L, L = I - D^-1 Adj);

and ``lambda_0`` a zeroth-order term that makes it proper (the evidence chooses both).  Vertex
location is numpy (scipy's Delaunay); the weights are JAX (:func:`barycentric`).
"""

from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from .core.lens import deflect

__all__ = ["SourceMesh", "barycentric", "REGULARISATIONS", "gradient_form", "curvature_form", "mesh_bytes"]

REGULARISATIONS = ("gradient", "curvature")


def gradient_form(n, edges):
    """``R`` (n, n) with ``s' R s = sum_(i,j) in edges (s_i - s_j)^2``: the graph Laplacian."""
    R = np.zeros((n, n))
    i, j = np.asarray(edges).T
    np.add.at(R, (i, i), 1.0)
    np.add.at(R, (j, j), 1.0)
    np.add.at(R, (i, j), -1.0)
    np.add.at(R, (j, i), -1.0)
    return R


def curvature_form(n, edges):
    """``R = L'L`` (n, n), ``(L s)_i = s_i - mean_(j ~ i) s_j`` over i's graph neighbours."""
    adj = np.zeros((n, n))
    i, j = np.asarray(edges).T
    adj[i, j] = adj[j, i] = 1.0
    deg = adj.sum(axis=1)
    L = np.eye(n) - adj / np.where(deg > 0, deg, 1.0)[:, None]
    return L.T @ L


def barycentric(px, py, T, r):
    """Barycentric weights ``(N, 3)`` of points ``px, py`` (N,) in their triangles, given each
    point's triangle's affine map ``T`` (N, 2, 2) and origin ``r`` (N, 2) (scipy's
    ``Delaunay.transform``).  Traceable in the points."""
    d = jnp.stack([px - r[:, 0], py - r[:, 1]], axis=-1)
    b = jnp.einsum("nij,nj->ni", T, d)
    return jnp.concatenate([b, 1.0 - jnp.sum(b, axis=-1, keepdims=True)], axis=-1)


@dataclass(frozen=True, eq=False)
class SourceMesh:
    """Vertices ``(K, 2)`` [arcsec, source plane] and their Delaunay triangulation."""

    vertices: np.ndarray
    theta_pilot: float  # the theta_E [arcsec] at which the vertices were traced (0: untraced)
    lens: tuple  # (zx, zy) [arcsec]
    stride: int
    _tri: object = field(repr=False, default=None)

    def __post_init__(self):
        from scipy.spatial import Delaunay

        v = np.asarray(self.vertices, float)
        if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3 or not np.all(np.isfinite(v)):
            raise InputError(f"a source mesh needs >= 3 finite 2-D vertices, got shape {v.shape}")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "_tri", Delaunay(v))

    @property
    def size(self):
        return len(self.vertices)

    @classmethod
    def from_pixels(cls, grid, zx, zy, theta_pilot=0.0, *, pad=0, stride=2, near_radius=6.0, pad_stride=None):
        """Vertices at the pixel centres of ``grid`` padded by ``pad`` pixels: every pixel
        within ``near_radius`` pixels of the lens at ``(zx, zy)`` [arcsec], every ``stride``-th
        pixel (per axis) in the rest of the box, every ``pad_stride``-th (default ``3 stride``)
        in the padding, and the padded field's corners.  ``theta_pilot`` > 0 [arcsec]: the
        centres traced through the lens of that Einstein radius (PyAutoLens's way), pixels
        inside its ring (whose rays land far out, the minor images) left out; 0: untraced (the
        default of :func:`~nsmass.inference.pixel_source.fit_pixels`, by measurement: see its
        module).  The hull holds every ray from outside the Einstein ring of any theta_E that
        the instrument's sub-pixels send."""
        if not (np.isfinite(theta_pilot) and theta_pilot >= 0):
            raise InputError(f"the mesh's pilot theta_E must be >= 0 arcsec, got {theta_pilot!r}")
        stride = int(stride)
        if stride < 1:
            raise InputError(f"the mesh stride must be >= 1 pixel, got {stride}")
        pad_stride = 3 * stride if pad_stride is None else int(pad_stride)
        ps = grid.pixscale
        cx, cy = grid.centre
        ix = np.arange(-pad, grid.nx + pad)
        iy = np.arange(-pad, grid.ny + pad)
        X, Y = np.meshgrid(ix, iy)
        in_box = (X >= 0) & (X < grid.nx) & (Y >= 0) & (Y < grid.ny)
        xo, yo = (X - cx) * ps, (Y - cy) * ps  # offsets from the central pixel [arcsec]
        r = np.hypot(xo - zx, yo - zy)
        # strides anchored on the lens's nearest pixel, so the lens sits on the finer lattice
        jx, jy = int(round(zx / ps + cx)), int(round(zy / ps + cy))
        on = lambda s: ((X - jx) % s == 0) & ((Y - jy) % s == 0)  # noqa: E731
        keep = np.where(in_box, (r <= near_radius * ps) | on(stride), on(pad_stride))
        if theta_pilot > 0:
            keep &= r > 1.05 * theta_pilot
        # the padded field's corners, untraced, a pixel beyond its sub-pixels: a ray from outside
        # the Einstein ring moves towards the lens (phi = theta - f (theta - z), 0 < f < 1), so at
        # any theta_E it lands inside the (convex) box and so inside the hull
        e = (pad + 1.5) * ps
        lox, hix = -cx * ps - e, (grid.nx - 1 - cx) * ps + e
        loy, hiy = -cy * ps - e, (grid.ny - 1 - cy) * ps + e
        px, py = xo[keep], yo[keep]
        if theta_pilot > 0:
            px, py, _ = (np.asarray(v) for v in deflect(px, py, zx, zy, theta_pilot ** 2))
        px = np.concatenate([np.asarray(px), [lox, hix, lox, hix]])
        py = np.concatenate([np.asarray(py), [loy, loy, hiy, hiy]])
        return cls(np.column_stack([px, py]), float(theta_pilot), (float(zx), float(zy)),
                   stride)

    def edges(self):
        """The triangulation's edges ``(E, 2)``, each once (i < j)."""
        s = self._tri.simplices
        e = np.concatenate([s[:, [0, 1]], s[:, [1, 2]], s[:, [0, 2]]])
        e.sort(axis=1)
        return np.unique(e, axis=0)

    def regularisation(self, kind):
        """The form ``R`` (K, K) of ``kind`` (:data:`REGULARISATIONS`)."""
        if kind == "gradient":
            return gradient_form(self.size, self.edges())
        if kind == "curvature":
            return curvature_form(self.size, self.edges())
        raise InputError(f"unknown regularisation {kind!r}: choose from {', '.join(REGULARISATIONS)}")

    def locate(self, px, py):
        """For source-plane points (N,): ``(vertex ids (N, 3), T (N, 2, 2), r (N, 2), inside (N,))``
        of each point's triangle (numpy; points outside the mesh get triangle 0, ``inside``
        false)."""
        pts = np.column_stack([np.asarray(px, float).ravel(), np.asarray(py, float).ravel()])
        s = self._tri.find_simplex(pts)
        inside = s >= 0
        s = np.where(inside, s, 0)
        tr = self._tri.transform[s]
        return self._tri.simplices[s], tr[:, :2, :], tr[:, 2, :], inside

    def interpolate(self, values, px, py):
        """The mesh function of vertex ``values`` (K,) at points ``px, py`` (any shape; zero
        outside the mesh) -- numpy, for reconstructions and tests."""
        vid, T, r, inside = self.locate(px, py)
        w = np.asarray(barycentric(np.ravel(px), np.ravel(py), T, r))
        out = np.sum(w * np.asarray(values, float)[vid], axis=1) * inside
        return out.reshape(np.shape(px))

    def spacing(self):
        """Median edge length [arcsec]."""
        e = self.edges()
        return float(np.median(np.hypot(*(self.vertices[e[:, 0]] - self.vertices[e[:, 1]]).T)))

    def to_dict(self):
        return {"mesh": "Delaunay of pixel centres" + (" traced at theta_pilot" if self.theta_pilot > 0 else ""), "vertices": self.size, "stride": self.stride,
                "theta_pilot": self.theta_pilot, "median_spacing": self.spacing(),
                "interpolation": "barycentric (piecewise linear)"}


def mesh_bytes(K, n_rows):
    """Bytes of a mesh fit's dense products: the design (``n_rows`` x K, three copies) and the
    K x K normal matrix, regularisation form, eigenvectors and rotated copies (six)."""
    return int(n_rows) * int(K) * 8 * 3 + 6 * int(K) ** 2 * 8

