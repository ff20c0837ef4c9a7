r"""theta_E with a pixelated source plane, its regularisation set by the evidence.

The source is a :class:`~nsmass.model.source_mesh.SourceMesh` function (a Delaunay mesh of
image pixels traced at a pilot theta_E, barycentric interpolation), so the image is linear in
the vertex values ``s`` as it is in shapelet coefficients: the design's columns are the
vertices' interpolation weights at the instrument's sub-pixels (ray-traced at the trial
theta_E), sent through the same PSF and pixel response as every other path
(:func:`~nsmass.model.design.through_instrument`), with the lens's light as a flat-prior
column.  The prior ``s ~ N(0, Lambda^-1)``, ``Lambda = lambda_r R + lambda_0 I``, is proper;
in the eigenbasis ``R = U diag(D) U'`` it is diagonal, ``lambda_r D + lambda_0``, so the
evidence is the shapelets' formula (:func:`~nsmass.inference.source.order_prior_neg2lnz`,
Suyu et al. 2006; Dye & Warren 2005) on the rotated normal equations ``U'AU``, ``U'P``, with its
exact gradient in ``(ln lambda_r, ln lambda_0)``, and the two families' evidences compare on
the same data (the same omitted data constant).

theta_E's posterior is the evidence with ``(lambda_r, lambda_0)`` maximised at every theta_E
(the mesh and the form ``R`` held: fixed at the pilot, the curve is continuous in theta_E),
under a flat prior (:func:`~nsmass.inference.evidence_curve.evidence_posterior`).  The pilot
is the best point of a coarse evidence grid with the mesh traced at the range's geometric
middle, unless one is given; the regularisation form (gradient or curvature) is the one of
higher evidence at the pilot.
"""

import math
import time
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import minimize

from ..errors import InputError
from ..memory import memory_budget, require_memory
from ..model.core.lens import deflect
from ..model.design import through_bytes, through_instrument
from ..model.source_mesh import REGULARISATIONS, SourceMesh, barycentric, mesh_bytes
from .evidence_curve import evidence_posterior, one_sided
from .fit import chi2_problems, misfit_problems, near_lens_misfit
from .source import _normal_products, _source_setup, order_prior_neg2lnz

__all__ = ["PixelFit", "MeshSystem", "fit_pixels", "mesh_normal", "STRENGTH_BOUNDS", "ZEROTH_BOUNDS", "STRIDE"]

STRIDE = 2  # image pixels per source vertex along each axis away from the lens (one per pixel near it)
NEAR_RADIUS_PIX = 6.0  # every pixel within this many of the lens is a vertex
STRENGTH_BOUNDS = (1e-6, 1e6)  # lambda_r, times mean diag(A) / mean eig(R): the data's weight per vertex
ZEROTH_BOUNDS = (1e-14, 1e2)  # lambda_0, times mean diag(A)
BRENT_XATOL = 1e-3  # the posterior mode's search, in its bracket's width (evidence_curve.evidence_posterior)
HYPER_GTOL = 1e-4  # the hyperparameters' L-BFGS-B stop, d(-2 ln Z)/d ln lambda (the value then to ~1e-8)
PILOT_MOVE = 0.1  # the mesh is traced again at the pilot when it moved by more than this (relative)


# --------------------------------------------------------------------------- normal equations
@partial(jax.jit, static_argnames=("K", "instrument", "shape"))
def _mesh_products(px, py, vid, T, r, live, d, w, point, *, K, instrument, shape):
    """``(A, P, d'Wd)`` of the mesh design: sub-pixels (N,) at source-plane ``px, py`` in
    triangles of vertices ``vid`` (N, 3) with affine maps ``T, r``; ``live`` false outside the
    mesh or on the lens."""
    wts = barycentric(px, py, T, r) * live[:, None]
    if instrument is None:
        n = px.shape[0]
        L = jnp.zeros((n, K), px.dtype).at[jnp.arange(n)[:, None], vid].add(wts)
    else:
        def columns(idx):
            hit = vid[None, :, :] == idx[:, None, None]
            return jnp.sum(jnp.where(hit, wts[None], 0.0), axis=-1).reshape((idx.shape[0],) + shape)

        L = through_instrument(instrument, columns, K)
    return _normal_products(L, point, d, w)


def mesh_normal(mesh, inst, args, point, theta_e):
    """``(A, P, d'Wd)`` (numpy) of ``mesh`` at ``theta_e`` [arcsec]; ``inst``, ``args``,
    ``point`` as :func:`~nsmass.inference.source._source_setup` returns them."""
    x, y, d, w, zx, zy = args
    px, py, at_lens = (np.asarray(v) for v in deflect(np.asarray(x), np.asarray(y), float(zx), float(zy),
                                                      float(theta_e) ** 2))
    vid, T, r, inside = mesh.locate(px, py)
    live = inside & ~at_lens
    shape = None if inst is None else inst.sub_shape
    out = _mesh_products(jnp.asarray(px), jnp.asarray(py), jnp.asarray(vid), jnp.asarray(T), jnp.asarray(r),
                         jnp.asarray(live, float), d, w, point, K=mesh.size, instrument=inst, shape=shape)
    return tuple(np.asarray(v, float) for v in out)


@partial(jax.jit, static_argnames=("instrument", "shape"))
def _mesh_image(px, py, vid, T, r, live, values, *, instrument, shape):
    sky = jnp.sum(barycentric(px, py, T, r) * live[:, None] * values[vid], axis=-1)
    return sky if instrument is None else instrument.apply(sky.reshape(shape)).ravel()


def mesh_image(mesh, inst, args, theta_e, values):
    """The image (N_pix,) of the mesh function ``values`` (K,) at ``theta_e`` through ``inst``
    (one pass through the telescope, not a design)."""
    x, y, _, _, zx, zy = args
    px, py, at_lens = (np.asarray(v) for v in deflect(np.asarray(x), np.asarray(y), float(zx), float(zy),
                                                      float(theta_e) ** 2))
    vid, T, r, inside = mesh.locate(px, py)
    out = _mesh_image(jnp.asarray(px), jnp.asarray(py), jnp.asarray(vid), jnp.asarray(T), jnp.asarray(r),
                      jnp.asarray(inside & ~at_lens, float), jnp.asarray(values, float), instrument=inst,
                      shape=None if inst is None else inst.sub_shape)
    return np.asarray(out, float)


# --------------------------------------------------------------------------- the evidence
@dataclass
class MeshSystem:
    """The evidence of one set of normal equations in the prior's ``(lambda_r, lambda_0)``:
    ``A``, ``P`` rotated into the eigenbasis of ``R`` (vertex block; flat amplitudes after)."""

    A: np.ndarray
    P: np.ndarray
    dWd: float
    D: np.ndarray  # eigenvalues of R (K,)
    K: int
    scale_r: float  # lambda_r's unit: mean diag(A) / mean D
    scale_0: float  # lambda_0's unit: mean diag(A)

    @classmethod
    def build(cls, A, P, dWd, U, D):
        K = len(D)
        Q = np.eye(len(P))
        Q[:K, :K] = U
        Ar, Pr = Q.T @ A @ Q, Q.T @ P
        sa = float(np.mean(np.diag(A)[:K]))
        if not sa > 0:
            raise InputError("no pixel sees the source mesh (every vertex's design column is zero)")
        return cls(0.5 * (Ar + Ar.T), Pr, float(dWd), np.asarray(D, float), K, sa / float(np.mean(D)), sa)

    def lam(self, x):
        lr, l0 = self.scale_r * math.exp(x[0]), self.scale_0 * math.exp(x[1])
        return np.concatenate([lr * self.D + l0, np.zeros(len(self.P) - self.K)]), lr, l0

    def neg2lnz(self, x):
        """``(-2 ln Z, gradient in (ln lambda_r, ln lambda_0))`` at ``x = (ln x_r, ln x_0)``."""
        lam, lr, l0 = self.lam(x)
        v, g = order_prior_neg2lnz(self.A, self.P, self.dWd, lam)
        g = g[:self.K]
        return v, np.array([lr * float(g @ self.D), l0 * float(g.sum())])

    def optimise(self, start=None, strength_bounds=STRENGTH_BOUNDS):
        """Maximise the evidence: ``(x, -2 ln Z, bounds hit)``, ``x = (ln x_r, ln x_0)``."""
        b = [tuple(math.log(v) for v in strength_bounds), tuple(math.log(v) for v in ZEROTH_BOUNDS)]

        def f(x):
            try:
                return self.neg2lnz(x)
            except np.linalg.LinAlgError:
                return np.inf, np.zeros(2)

        if start is None:
            grid = [(u, z) for u in np.linspace(*b[0], 9) for z in np.linspace(*b[1], 9)]
            start = min(grid, key=lambda p: f(p)[0])
        start = [min(max(s, lo), hi) for s, (lo, hi) in zip(start, b)]
        res = minimize(f, start, jac=True, method="L-BFGS-B", bounds=b,
                       options={"ftol": 1e-12, "gtol": HYPER_GTOL, "maxiter": 200})
        x = [float(v) for v in res.x]
        hit = []
        if min(x[0] - b[0][0], b[0][1] - x[0]) < 1e-3:
            hit.append(f"regularisation strength at the bound {math.exp(x[0]):.3g} of [{strength_bounds[0]:.3g}, "
                       f"{strength_bounds[1]:.3g}] (--regularisation-range)")
        if min(x[1] - b[1][0], b[1][1] - x[1]) < 1e-3:
            hit.append(f"zeroth-order prior at the bound {math.exp(x[1]):.3g} of [{ZEROTH_BOUNDS[0]:.3g}, "
                       f"{ZEROTH_BOUNDS[1]:.3g}]")
        return x, float(res.fun), hit

    def chi2(self, x):
        """The residual chi^2 at the amplitudes' posterior mean."""
        lam, _, _ = self.lam(x)
        a = np.linalg.solve(self.A + np.diag(lam), self.P)
        return float(self.dWd - 2 * a @ self.P + a @ self.A @ a)

    def posterior_mean(self, x):
        """The amplitudes' posterior mean (rotated basis, flat amplitudes last) and covariance,
        the residual chi^2 there and the effective number of parameters."""
        lam, _, _ = self.lam(x)
        Mi = np.linalg.inv(self.A + np.diag(lam))
        a = Mi @ self.P
        chi2 = self.dWd - 2 * a @ self.P + a @ self.A @ a
        gamma = float(len(lam) - np.sum(lam * np.diag(Mi)))
        return a, Mi, float(chi2), gamma


# --------------------------------------------------------------------------- the fit
@dataclass
class PixelFit:
    """theta_E from the pixelated source (its evidence posterior)."""

    theta_e: float
    err_minus: float
    err_plus: float
    interval68: tuple
    interval95: tuple
    neg2lnz: float  # at the mode (the same data constant as the shapelets' evidence)
    regularisation: str
    strength: float  # lambda_r / (its unit)
    zeroth: float  # lambda_0 / (its unit)
    reduced_chi2: float
    chi2: float
    dof: float
    mesh: SourceMesh = field(repr=False)
    source_values: np.ndarray = field(repr=False)  # the posterior mean at the mode, per vertex
    lens_flux: float = None
    lens_flux_err: float = None  # conditional on theta_E
    misfit: dict = None
    grid: np.ndarray = field(repr=False, default=None)
    neg2lnz_grid: np.ndarray = field(repr=False, default=None)
    candidates: dict = field(default_factory=dict)  # regularisation -> -2 ln Z at the pilot
    warnings: list = field(default_factory=list)
    at_end: bool = False
    builds: int = 0
    wall_s: float = 0.0

    scan_chi2: np.ndarray = field(repr=False, default=None)  # chi^2 at the points of ``grid``
    scan_neg2lnz: np.ndarray = field(repr=False, default=None)  # -2 ln Z at the points of ``grid``
    sigma_curvature: float = float("nan")  # the curve's curvature at the mode
    limit95: dict = None  # at the range's end: the one-sided 95 % bound (evidence_curve.one_sided)

    @property
    def sigma(self):
        return 0.5 * (self.interval68[1] - self.interval68[0])

    def to_dict(self):
        two = not self.at_end  # (at the range's end: the bound limit95, no two-sided interval)
        return {"source": "pixels", "theta_e": self.theta_e, "err_minus": self.err_minus if two else None,
                "err_plus": self.err_plus if two else None, "sigma": self.sigma if two else None,
                "sigma_curvature": self.sigma_curvature,
                "interval68": list(self.interval68) if two else None,
                "interval95": list(self.interval95) if two else None,
                "neg2lnz": self.neg2lnz, "regularisation": self.regularisation,
                "prior": {"form": self.regularisation, "strength": self.strength, "zeroth": self.zeroth,
                          "precision": "lambda_r R + lambda_0 I"},
                "candidates": self.candidates, "mesh": self.mesh.to_dict(), "reduced_chi2": self.reduced_chi2,
                "chi2": self.chi2, "dof": self.dof, "lens_flux": self.lens_flux, "lens_flux_err": self.lens_flux_err,
                "misfit": self.misfit, "at_range_end": self.at_end, "limit95": self.limit95,
                "grid": [float(v) for v in self.grid], "neg2lnz_grid": [float(v) for v in self.neg2lnz_grid],
                "builds": self.builds, "wall_s": self.wall_s, "warnings": self.warnings}


def _check_budget(data, inst, K, n_flat, budget):
    rows = data.grid.npix
    need = mesh_bytes(K + n_flat, rows) + (0 if inst is None else through_bytes(inst, K))
    require_memory(need, f"the pixelated source ({K} mesh vertices on {rows} pixels)",
                   "raise --mesh-stride (fewer vertices) or fit a smaller field", budget)


def fit_pixels(data, lens_pix, theta_range, *, instrument=None, lens_light=None, theta_pilot=None, stride=STRIDE,
               near_radius=NEAR_RADIUS_PIX, trace=False, regularisation="auto", strength_bounds=STRENGTH_BOUNDS,
               n_grid=9, refine=15, grid=None, budget=None, progress=False):
    """theta_E's posterior with a pixelated source (see the module docstring).
    ``theta_range`` ``(lo, hi)`` [arcsec]; ``stride``: image pixels per vertex away from the
    lens (every pixel within ``near_radius`` of it); ``trace``: the mesh traced at a pilot
    theta_E (``theta_pilot``, default the best of a coarse evidence grid) rather than the pixel
    centres themselves; ``regularisation``: ``gradient``, ``curvature`` or ``auto`` (the
    evidence's at the pilot, or at the range's geometric middle); ``strength_bounds``: the
    range of ``lambda_r`` in its unit; ``grid``: the coarse points of the posterior's search (a
    scan's grid; default ``n_grid`` over the range).  Returns a :class:`PixelFit`."""
    from tqdm.auto import tqdm

    t0 = time.time()
    lo, hi = (float(v) for v in theta_range)
    if not (0 < lo < hi):
        raise InputError(f"the theta_E range must satisfy 0 < lo < hi arcsec, got [{lo:g}, {hi:g}]")
    slo, shi = (float(v) for v in strength_bounds)
    if not (np.isfinite(slo) and np.isfinite(shi) and 0 < slo < shi):
        raise InputError(f"the regularisation range must satisfy 0 < lo < hi, got [{slo:g}, {shi:g}]")
    forms = REGULARISATIONS if regularisation == "auto" else (regularisation,)
    if any(f not in REGULARISATIONS for f in forms):
        raise InputError(f"unknown regularisation {regularisation!r}: choose from auto, {', '.join(REGULARISATIONS)}")
    if theta_pilot is not None and not (np.isfinite(theta_pilot) and lo <= theta_pilot <= hi):
        raise InputError(f"the pilot theta_E must lie in the range [{lo:g}, {hi:g}] arcsec, got {theta_pilot!r}")
    inst, args, point = _source_setup(data, lens_pix, instrument, lens_light)
    zx, zy = float(args[4]), float(args[5])
    pad = 0 if inst is None else inst.pad
    n_flat = 0 if point is None else 1
    budget = memory_budget() if budget is None else budget
    bar = tqdm(disable=not progress, desc="pixelated source", unit="build")
    builds = [0]

    def make(theta):
        mesh = SourceMesh.from_pixels(data.grid, zx, zy, theta, pad=pad, stride=stride, near_radius=near_radius)
        _check_budget(data, inst, mesh.size, n_flat, budget)
        return mesh, {f: np.linalg.eigh(mesh.regularisation(f))[::-1] for f in forms}  # (U, D)

    def normal(mesh, t):
        builds[0] += 1
        bar.update()
        return mesh_normal(mesh, inst, args, point, t)

    try:
        pilot = math.sqrt(lo * hi) if theta_pilot is None else float(theta_pilot)
        mesh, eig = make(pilot if trace else 0.0)
        if trace and theta_pilot is None:  # the pilot: the best of a coarse grid, the mesh at the middle
            start = [None]

            def coarse(t):
                x, v, _ = MeshSystem.build(*normal(mesh, t), *eig[forms[0]]).optimise(start[0], (slo, shi))
                start[0] = x
                return v

            ts = np.linspace(lo, hi, n_grid)
            vs = np.array([coarse(t) for t in ts])
            i = int(np.clip(np.argmin(vs), 1, n_grid - 2))
            den = vs[i - 1] - 2 * vs[i] + vs[i + 1]
            pilot = float(ts[i] + 0.5 * (ts[1] - ts[0]) * (vs[i - 1] - vs[i + 1]) / den) if den > 0 else float(ts[i])
            pilot = min(max(pilot, lo), hi)
            if abs(pilot / mesh.theta_pilot - 1) > PILOT_MOVE:
                mesh, eig = make(pilot)
        A, P, dWd = normal(mesh, pilot)
        cands, starts = {}, {}
        for f in forms:
            x, v, _ = MeshSystem.build(A, P, dWd, *eig[f]).optimise(None, (slo, shi))
            cands[f], starts[f] = v, x
        form = min(cands, key=cands.get)
        U, D = eig[form]
        start = [starts[form]]
        memo, best = {}, {}  # theta -> (x, bounds hit, chi^2); the lowest point's system (one K x K kept)

        def value(t):
            s = MeshSystem.build(*normal(mesh, t), U, D)
            x, v, hit = s.optimise(start[0], (slo, shi))
            start[0] = x
            memo[t] = (x, hit, s.chi2(x))
            if not best or v < best["v"]:
                best.update(v=v, t=t, s=s)
            return v

        # (the untraced mesh has no pilot: the form is chosen at the range's middle; BRENT_XATOL of a
        # bracket of two grid steps is ~0.02 sigma on the study's images)
        curve = evidence_posterior(value, lo, hi, pilot if trace else None, n_grid=n_grid, refine=refine,
                                   coarse=grid, xatol=BRENT_XATOL)
        x, hit, _ = memo[curve.theta_e]
        s = best["s"] if best["t"] == curve.theta_e else MeshSystem.build(*normal(mesh, curve.theta_e), U, D)
        a, C, chi2, gamma = s.posterior_mean(x)
        dof = max(data.n_good - gamma - 1, 1.0)
        values = U @ a[:mesh.size]
        # the near-lens misfit (LensLikelihood.misfit's rule) at the posterior mean
        t, h = curve.theta_e, 1e-3 * curve.theta_e
        light = 0.0 if point is None else float(a[mesh.size]) * np.asarray(point)
        m, mp, mm = (mesh_image(mesh, inst, args, tt, values) + light for tt in (t, t + h, t - h))
        misfit = near_lens_misfit(np.asarray(args[2]), np.asarray(args[3]), m, (mp - mm) / (2 * h), dof, data.n_good,
                                  data.grid, zx, zy)
        scan_chi2 = None if grid is None else np.array([memo[float(g)][2] for g in grid])
        scan_v = None if grid is None else np.array([curve.neg2lnz[np.searchsorted(curve.grid, g)] for g in grid])
    finally:
        bar.close()
    warns = [f"pixelated source: {h}" for h in hit]
    if curve.at_end:
        warns.append(f"pixelated source: theta_E's posterior peaks at the end of the range [{lo:g}, {hi:g}]\": "
                     "a bound, not a measurement")
    warns += chi2_problems(chi2, dof, "a finer mesh stride, or check the PSF and variance")
    warns += misfit_problems(misfit, "the pixelated source does not hold the galaxy there (a finer mesh stride, or "
                                     "the lens position)")
    flux, flux_err = (float(a[mesh.size]), float(np.sqrt(C[mesh.size, mesh.size]))) if n_flat else (None, None)
    return PixelFit(curve.theta_e, curve.err_minus, curve.err_plus, curve.interval68, curve.interval95,
                    float(np.min(curve.neg2lnz)), form, math.exp(x[0]), math.exp(x[1]),
                    chi2 / dof, chi2, dof, mesh, values, flux, flux_err, misfit, curve.grid, curve.neg2lnz, cands,
                    warns, curve.at_end, builds[0], time.time() - t0, scan_chi2, scan_v, curve.width,
                    one_sided(curve, lo, hi))
