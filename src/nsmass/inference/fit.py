"""Fitting theta_E for one image at a fixed lens position.

:class:`LensLikelihood` wraps the marginal likelihood (fast expansion or dense direct
path) behind one jitted function of theta_E, validates the geometry, estimates memory
before building anything, and turns conditioning flags into clear errors.
"""

import math
from dataclasses import dataclass
from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import brentq

from ..errors import InputError
from ..memory import memory_budget, require_memory
from ..model.design import design_bytes, telescope_design, through_bytes
from ..model.image import telescope_image
from ..model.instrument import instrument_for
from ..model.pixels import validate_lens
from ..model.shapelets import ShapeletBasis
from .expansion import (DEFAULT_EPS, DEFAULT_ORDER, expansion_marginal, expansion_normal, expansion_terms, in_range,
                        near_count, near_pixels, near_radius)
from . import ahead, normals
from .parallel import build_workers, map_builds, side_by_side
from .marginal import check_conditioning, marginal_likelihood, normal_equations, solve_normal
from .optimize import OPTIMISER_CONSTANTS, parabolic_search
from .rules import at_bracket_edge

__all__ = ["LensLikelihood", "ThetaFit", "FitResult", "memory_budget", "validate_lens", "prior_precision", "likelihood_bytes",
           "near_count", "chi2_sigma", "chi2_problems", "near_lens_misfit", "misfit_problems", "MISFIT_SIGMA", "NEAR_INFORMATION", "choose_method", "path_bytes", "grid_basins"]

METHODS = ("fast", "direct")
# the near disc's share of the pixels above which the fast path is no faster than the dense
# one (its series are built for nothing): a fine basis or a wide theta_E range
NEAR_FRACTION_MAX = 0.25
# The misfit rule: a chi^2 whose upper-tail probability is that of a Gaussian beyond
# MISFIT_SIGMA standard deviations says the model does not hold the data.
MISFIT_SIGMA = 3.0
# The near-lens region of the misfit test: the pixels that hold this fraction of the
# Fisher information on theta_E (where theta_E is measured).
NEAR_INFORMATION = 0.9
# The best fit's parabolic steps (from the lowest grid point, in its bracket) end when theta_E
# is known to this many grid-curvature sigma: the errors are quoted to 2-3 digits, and each
# further digit costs a likelihood build.
FIT_SIGMAS = 1e-4
# ... in each of the grid's (at most) MAX_BASINS lowest basins, keeping the lowest minimum.
MAX_BASINS = 4
# A fit at an end of the range reports a one-sided 95 % limit: -2 ln L risen by chi2_1's 90th
# percentile (scipy.stats.chi2.ppf(0.90, 1)), a Gaussian's 1.645 sigma
LIMIT_DELTA = 2.705543454095404
PROBE_EVALS = 8  # likelihood builds to probe a basin other than the lowest grid point's
# The parabolic steps' other stopping rule (optimize.parabolic_search): the last vertex promises,
# and the last point gained, less than this in -2 ln L (in the lowest basin; in a probe); and the
# builds the lowest basin's search may take
FIT_FTOL, PROBE_FTOL, FIT_EVALS = 1e-3, 0.1, 20


def chi2_sigma(chi2, dof):
    """Significance of a chi^2 excess, in Gaussian standard deviations: the z with the same
    upper-tail probability as ``chi2`` for ``dof`` (not necessarily integer) degrees of
    freedom; negative for a chi^2 below its expectation.  Where that probability
    underflows (z > ~37), Wilson & Hilferty's (1931) cube-root transform, which is within a
    few per cent there and never infinite."""
    from scipy.stats import chi2 as chi2_dist, norm

    if not (dof > 0 and math.isfinite(chi2)):
        return float("nan")
    p = float(chi2_dist.sf(chi2, dof))
    if p > 1e-300:
        return float(norm.isf(p))
    q = 2.0 / (9.0 * dof)
    return float(((chi2 / dof) ** (1.0 / 3.0) - (1.0 - q)) / math.sqrt(q))


def likelihood_bytes(grid, basis, method="fast", theta_e_max=0.02, order=DEFAULT_ORDER, eps_max=DEFAULT_EPS):
    """Peak bytes of one likelihood build: the dense design (direct path), or the
    far-field series ``(M+1) K^2`` with its accumulator, the pair factors
    ``(M+1) (n+1)^2 (nx+ny)`` and the near-field rows (fast path)."""
    K, n1 = basis.size, basis.n_max + 1
    if method == "direct":
        return design_bytes(grid.npix, K)
    series = 2 * (order + 1) * K * K * 8
    pairs = 2 * (order + 1) * n1 * n1 * (grid.nx + grid.ny) * 8
    return series + pairs + design_bytes(near_count(grid, theta_e_max, basis, eps_max), K)


def prior_precision(prior_sigma, basis):
    """Diagonal prior precision ``1/sigma_a^2`` (None = flat prior)."""
    if prior_sigma is None:
        return None
    s = np.broadcast_to(np.asarray(prior_sigma, float), (basis.size,))
    if not np.all(np.isfinite(s) & (s > 0)):
        raise InputError(f"coefficient prior sigma must be finite and > 0, got {prior_sigma!r}")
    return jnp.asarray(1.0 / s**2)


class _OnFirstRead:
    """A dataclass field given a value or a zero-argument callable, the callable evaluated
    once, when the field is first read (``FitResult.dof`` under a prior: the effective dof
    need a normal matrix that most callers -- the samplers' starting points -- never read)."""

    def __set_name__(self, owner, name):
        self._attr = "_value_" + name

    def __get__(self, obj, objtype=None):
        if obj is None:  # the dataclass asks for the default
            return None
        v = obj.__dict__[self._attr]
        if callable(v):
            v = obj.__dict__[self._attr] = v()
        return v

    def __set__(self, obj, value):
        obj.__dict__[self._attr] = value


@dataclass
class FitResult:
    theta_e: float
    err_minus: float
    err_plus: float
    sigma_laplace: float
    neg2lnl: float
    chi2: float
    dof: float = _OnFirstRead()  # N - K - 1, or N - gamma - 1 under a prior (effective_parameters)
    lo: float = None  # the searched range [arcsec]
    hi: float = None
    limit95: tuple = None  # ("upper" | "lower", theta_E [arcsec]): a fit at an end of the range (LIMIT_DELTA)

    @property
    def reduced_chi2(self):
        return self.chi2 / self.dof

    @property
    def chi2_sigma(self):
        """The residual chi^2's excess over its ``dof`` in Gaussian sigma (:func:`chi2_sigma`)."""
        return chi2_sigma(self.chi2, self.dof)

    @property
    def at_edge(self):
        """The best fit sits on an end of the searched range: the minimum may lie outside."""
        if self.lo is None or self.hi is None:
            return False
        return at_bracket_edge(self.theta_e, self.lo, self.hi)

    def problems(self):
        """Plain-language reasons not to trust this fit (empty when there are none)."""
        out = []
        if self.at_edge:
            lim = self.limit_text()
            out.append(f"the best fit theta_E = {self.theta_e:.6g}\" is at the edge of the searched range "
                       f"[{self.lo:.6g}, {self.hi:.6g}]\": the minimum may lie outside; widen the range"
                       + (f"; the data bound it on one side only: {lim}; limit95 in the JSON (statistical only: on "
                          "real galaxies the source model can take up the lensing, and on the study's images most "
                          "such limits missed the truth, docs/source_model.md)" if lim else ""))
        for name in ("err_minus", "err_plus", "sigma_laplace"):
            if not math.isfinite(getattr(self, name)):
                out.append(f"{name} could not be determined (the likelihood is flat or not convex there)")
        return out + chi2_problems(self.chi2, self.dof, "try --source auto, a larger basis or check the PSF and "
                                                          "variance")

    def limit_dict(self):
        """``limit95`` as the JSON holds it: None or ``{"kind", "theta_e"}``."""
        return None if self.limit95 is None else {"kind": self.limit95[0], "theta_e": self.limit95[1]}

    def limit_text(self, fmt=".6g", unit='"'):
        """``theta_E < X" (95 %, one-sided)`` (or ``>``) for a found limit, else ``""``."""
        return limit_text(self.limit_dict(), fmt, unit)

    def to_dict(self):
        return {
            "theta_e": self.theta_e,
            "err_minus": self.err_minus,
            "err_plus": self.err_plus,
            "sigma_laplace": self.sigma_laplace,
            "neg2lnl": self.neg2lnl,
            "chi2": self.chi2,
            "dof": self.dof,
            "reduced_chi2": self.reduced_chi2,
            "chi2_sigma": self.chi2_sigma,
            "at_grid_edge": self.at_edge,
            "limit95": self.limit_dict(),
        }


@lru_cache(maxsize=32)
def _fast_core(basis):
    """Jitted ``(theta_E, terms, zx, zy, prior) -> MarginalResult`` for one basis."""
    return jax.jit(lambda t, terms, zx, zy, prior: expansion_marginal(terms, t, zx, zy, basis, prior))


LENS_LIGHT = (None, "point")


@lru_cache(maxsize=32)
def _direct_design(grid, basis, zx, zy, instrument, lens_light):
    """Jitted ``theta_E -> L`` (N_pix, K [+1]): the dense model design for one geometry
    (:func:`~nsmass.model.design.telescope_design`)."""
    return jax.jit(lambda t: telescope_design(grid, basis, zx, zy, t, instrument, lens_light))


@lru_cache(maxsize=32)
def _direct_core(grid, basis, zx, zy, instrument, lens_light=None):
    """Jitted ``(theta_E, d, w, prior) -> MarginalResult`` of the dense path."""
    design = _direct_design(grid, basis, zx, zy, instrument, lens_light)
    return jax.jit(lambda t, d, w, prior: marginal_likelihood(design(t), d, w, prior))


@lru_cache(maxsize=32)
def _psf_fast_core(basis, lens_light):
    """Jitted ``(theta_E, terms, zx, zy, prior) -> MarginalResult`` of the convolved series
    (the geometry travels in the terms: one program per basis and shape)."""
    from .expansion_psf import psf_expansion_marginal

    return jax.jit(lambda t, terms, zx, zy, prior: psf_expansion_marginal(
        terms, t, zx, zy, basis=basis, prior_precision=prior, lens_light=lens_light))


# ``(theta_E, *args) -> (A, P, d^T W d)``: the normal equations of one build, with the
# same arguments as its core (the prior among them is not used: a joint fit applies one
# prior to the shared coefficients).  Not jitted alone: they are traced inside a joint
# core (:mod:`~nsmass.inference.joint`).  NaN ``d^T W d`` beyond the fast path's range.
@lru_cache(maxsize=32)
def _fast_normal(basis):
    def normal(t, terms, zx, zy, prior):
        A, P = expansion_normal(terms, t, zx, zy, basis)
        return A, P, jnp.where(in_range(terms, t), terms.dWd, jnp.nan)

    return normal


@lru_cache(maxsize=32)
def _direct_normal(grid, basis, zx, zy, instrument, lens_light):
    if basis.cx or basis.cy:
        def normal(t, d, w, prior):
            A, P = normal_equations(telescope_design(grid, basis, zx, zy, t, instrument, lens_light), d, w)
            return A, P, jnp.sum(w * d * d)

        return normal
    # the evidence search's program (beta traced, inference.source.normal_at_beta): the rung of
    # the chosen n_max, compiled there, serves the fit -- one compilation fewer
    from ..model.instrument import Instrument
    from .source import normal_at_beta, normal_static

    with jax.ensure_compile_time_eval():  # (cached: concrete arrays even if first built in a trace)
        xx, yy = grid.coordinates() if instrument is None else instrument.sub_coordinates()
        x, y = jnp.asarray(xx.ravel()), jnp.asarray(yy.ravel())
        point = None if lens_light is None else jnp.asarray(
            np.asarray((instrument or Instrument(grid)).point_source(zx, zy)).ravel())
    static = normal_static(basis, instrument)
    beta = float(basis.beta)

    def normal(t, d, w, prior):
        return normal_at_beta(beta, x, y, d, w, zx, zy, t, point, **static)

    normal.jitted = True  # (its calls take theta_E as a float, as the search's do: one program)
    return normal


@lru_cache(maxsize=32)
def _psf_fast_normal(basis, lens_light):
    from .expansion_psf import psf_expansion_normal

    def normal(t, terms, zx, zy, prior):
        A, P = psf_expansion_normal(terms, t, zx, zy, basis=basis, lens_light=lens_light)
        return A, P, jnp.where(in_range(terms, t), terms.dWd, jnp.nan)

    return normal


_solve = jax.jit(solve_normal)  # the dense path's solve of its kept normal equations


def _theta_arg(normal, t):
    """theta_E as the normal-equation builder ``normal`` takes it: a float for the evidence
    search's shared program, else an array."""
    return float(t) if getattr(normal, "jitted", False) else jnp.asarray(t)


@lru_cache(maxsize=32)
def _model_image(grid, basis, zx, zy, instrument, lens_light):
    """Jitted ``(theta_E, amplitudes) -> (N_pix,)``: the model image of the amplitudes (the
    lens's flux last with lens light) through the telescope."""
    K = basis.size

    def image(t, a):
        flux = None if lens_light is None else a[K]
        return telescope_image(grid, basis, a[:K], zx, zy, t, instrument, flux).ravel()

    return jax.jit(image)


@lru_cache(maxsize=32)
def _jitted(fn):
    """``jax.jit(fn)``, one per function (the normal-equation builders above are cached per
    geometry, so a likelihood's normal matrix compiles once, not op by op each call); ``fn``
    itself where it calls a jitted program."""
    return fn if getattr(fn, "jitted", False) else jax.jit(fn)


def amplitude_with_theta_error(amplitudes, j, theta_e, sigma_theta=None):
    """``(value, error)`` of linear amplitude ``j`` of ``amplitudes(theta_E) -> (a, C)``: the
    conditional error ``sqrt(C_jj)`` plus, given theta_E's error, ``(da_j/dtheta_E)^2
    sigma_theta^2`` (the slope by central differences)."""
    a, C = amplitudes(theta_e)
    var = float(C[j, j])
    if sigma_theta is not None and math.isfinite(sigma_theta) and sigma_theta > 0:
        h = min(0.5 * sigma_theta, 0.5 * theta_e)
        slope = (amplitudes(theta_e + h)[0][j] - amplitudes(theta_e - h)[0][j]) / (2 * h)
        var += float(slope) ** 2 * sigma_theta**2
    return float(a[j]), math.sqrt(var)


def solve_dense(A, P, prior=None):
    """``(a_hat, C)``: posterior mean and covariance of the amplitudes from the normal
    equations ``A``, ``P`` (numpy; ``prior`` the diagonal precision or None), Jacobi-scaled."""
    if prior is not None:
        A = A + np.diag(np.asarray(prior))
    sc = 1.0 / np.sqrt(np.where(np.diag(A) > 0, np.diag(A), 1.0))
    C = np.linalg.inv(A * sc[:, None] * sc[None, :]) * sc[:, None] * sc[None, :]
    return C @ P, C


def effective_parameters(A, prior):
    """``K - tr(Lambda C)``, ``C = (A + Lambda)^-1``: how many of the ``K`` amplitudes of the
    normal matrix ``A`` the data determine under the diagonal prior precision ``prior``
    (MacKay 1992's gamma; a zero precision, a flat prior, counts fully)."""
    lam = np.broadcast_to(np.asarray(prior, float), (A.shape[0],))
    _, C = solve_dense(A, np.zeros(A.shape[0]), lam)
    return float(A.shape[0] - np.sum(lam * np.diag(C)))


class ThetaFit:
    """What every theta_E likelihood offers on top of its compiled ``_core(t, *_args)``:
    checked evaluation, scans, the best fit and its errors.  Subclasses set ``_core``,
    ``_args``, ``_fn``, ``_f``, ``dof`` and define ``_ensure_range`` and ``_check``."""

    @staticmethod
    def _check_theta(theta):
        t = np.atleast_1d(np.asarray(theta, float))
        if not np.all(np.isfinite(t) & (t > 0)):
            raise InputError(f"theta_E must be > 0 arcsec, got {theta!r}")
        return t

    @property
    def neg2lnl_fn(self):
        """``theta_E -> -2 ln L`` (jitted, differentiable) for the current build.

        Valid for ``theta_E <= theta_e_max`` (fast path): beyond it the function returns
        NaN, never an inaccurate number -- call :meth:`evaluate`/:meth:`scan` (which
        rebuild) or build with a larger ``theta_e_max``."""
        return self._f

    def evaluate(self, theta_e):
        """:class:`~nsmass.inference.marginal.MarginalResult` at one theta_E (checked)."""
        t = float(self._check_theta(theta_e)[0])
        self._ensure_range(t)
        r = self._fn(jnp.asarray(t))
        self._check(r.rcond)
        return r

    def _workers(self):
        """Builds that may run at once (:mod:`~nsmass.inference.parallel`): on the dense path,
        where that many fit the memory budget together; 1 elsewhere (the fast path's are cheap,
        and it rebuilds itself when a crossing steps beyond its range)."""
        if getattr(self, "method", None) != "direct" or getattr(self, "_path_need", None) is None:
            return 1
        return build_workers(self._path_need, memory_budget() if self._budget is None else self._budget)

    def scan(self, thetas, progress=False):
        """``(neg2lnl, chi2)`` arrays over a theta_E grid (with a progress bar if ``progress``).

        Each point is one call of the build's compiled likelihood: a scan compiles nothing
        beyond it (a mapped scan was one more program per configuration, ~1 s of
        compilation on CPU, for the same numbers); on the dense path the points go
        :meth:`_workers` at a time."""
        from tqdm.auto import tqdm

        t = self._check_theta(thetas)
        self._ensure_range(float(t.max()))
        bar = tqdm(total=t.size, disable=not progress, desc="scan", unit="theta_E")

        def one(ti):
            r = self._fn(jnp.asarray(float(ti)))  # a weak scalar, as in evaluate: one program
            out = float(r.neg2lnl), float(r.chi2), float(r.rcond)
            bar.update(1)
            return out

        try:
            n2, c2, rc = (np.array(v) for v in zip(*map_builds(one, t, self._workers())))
        finally:
            bar.close()
        self._check(rc)
        return n2, c2

    def _built_thetas(self):
        """theta_E whose likelihood costs no build here (none by default)."""
        return []

    def best_fit(self, lo, hi, n_grid=24, grid=None, progress=False, locate=False):
        """Best theta_E in ``[lo, hi]``: ``n_grid`` equally spaced points, then parabolic
        steps from the grid's own values in the lowest point's basin (to 1e-4 of the grid's
        curvature sigma) and in each other basin the grid sees (probed; refined if deeper); the
        curvature error ``sigma_laplace`` from a central second difference at +-h about the
        minimum (h a quarter of the grid's curvature error, at most half a grid step, the
        stencil inside ``[lo, hi]``: the campaigns' rule); errors from the
        Delta(-2 ln L) = 1 crossings (``err_minus``/``err_plus``).

        ``grid``: ``(thetas, neg2lnl)`` of a scan already made on ``n`` equally spaced points
        from ``lo`` to ``hi`` (``np.linspace(lo, hi, n)``), used instead of a new grid when
        ``n >= 10`` (a coarser scan could miss the basin of the minimum).  ``progress``: a
        bar counting the likelihood evaluations.  ``locate``: return only the best theta_E
        (no curvature, no errors) -- the values it took are kept for the next fit of the same
        build, so locating first and fitting after costs no more than fitting.

        Every evaluation is a call of the build's compiled likelihood, so a fit compiles
        nothing else (an autodiff Newton program held the likelihood and its second
        derivative, several copies to compile for each configuration).  The stencil's
        relative error is ~h^2 f''''/(12 f''): ~1e-3 for these near-Gaussian curves."""
        lo, hi = (float(v) for v in self._check_theta([lo, hi]))
        if not hi > lo:
            raise InputError(f"theta_E range must have hi > lo, got [{lo}, {hi}]")
        if int(n_grid) != n_grid or n_grid < 3:
            raise InputError(f"the best fit's grid needs >= 3 points, got {n_grid!r}")
        self._ensure_range(hi)
        n_grid = int(n_grid)
        from tqdm.auto import tqdm

        bar = tqdm(disable=not progress, desc="best fit", unit="eval")
        # the searches, the stencil and the crossings revisit points (each a likelihood build); kept with
        # the build it belongs to (a located fit followed by the full one reuses them)
        # (and the theta_E whose normal equations were kept before this build's first fit: a
        # refit with a new prior searches from them -- taken once per build, so that a located fit
        # and the full one after it take the same steps)
        store = getattr(self, "_value_memo", None)
        if store is None or store[0] is not self._f:
            store = self._value_memo = (self._f, {}, tuple(self._built_thetas()))
        memo = store[1]

        def value(x):
            x = float(x)
            if x not in memo:
                bar.update(1)
                memo[x] = self._fn(jnp.asarray(x))  # the whole result: the best point's is reported
            return float(memo[x].neg2lnl)

        def f(x):
            v = value(x)
            return v if math.isfinite(v) else math.inf

        workers = self._workers()

        def prefetch(*xs, compiled=False):  # builds side by side (inference.parallel)
            todo = list(dict.fromkeys(float(x) for x in xs if float(x) not in memo))
            if workers > 1:
                if compiled:
                    side_by_side([partial(value, x) for x in todo], workers)
                else:  # (the first alone: it may compile the program)
                    map_builds(value, todo, workers)

        try:
            return self._best_fit(lo, hi, n_grid, grid, f, value, locate, prefetch,
                                  lambda calls: side_by_side(calls, workers), workers, store[2])
        finally:
            bar.close()

    def _best_fit(self, lo, hi, n_grid, grid, f, value, locate=False, prefetch=lambda *xs, compiled=False: None,
                  together=lambda calls: [c() for c in calls], workers=1, built=()):

        if grid is not None and len(grid[0]) >= 10 and np.allclose(grid[0], np.linspace(lo, hi, len(grid[0])),
                                                                 rtol=0, atol=1e-12 * hi):
            ts = np.asarray(grid[0], float)
            vals = np.array([v if math.isfinite(v) else math.inf for v in np.asarray(grid[1], float)])
            n_grid = ts.size
        else:
            ts = np.linspace(lo, hi, n_grid)
            prefetch(*ts)
            vals = np.array([f(x) for x in ts])
        if not np.isfinite(vals).any():
            raise InputError(f"-2 ln L is not finite anywhere on theta_E in [{lo:g}, {hi:g}]")
        dt = ts[1] - ts[0]

        def refine(i, probe=False):
            """Parabolic steps in grid point ``i``'s basin (:func:`parabolic_search` from that
            point and its neighbours' known values, the first pair side by side, steps of the
            grid sigma): ``(theta, -2 ln L, grid sigma)``, theta to FIT_SIGMAS of the grid
            sigma; ``probe``: to a tenth of it in at most PROBE_EVALS builds (is there a deeper
            minimum here?)."""
            j = min(max(i, 1), n_grid - 2)
            h_grid = (vals[j + 1] - 2 * vals[j] + vals[j - 1]) / dt**2
            sig_grid = math.sqrt(2.0 / h_grid) if math.isfinite(h_grid) and h_grid > 0 else dt
            near = range(max(i - 1, 0), min(i + 1, n_grid - 1) + 1)
            known = {float(ts[k]): float(vals[k]) for k in near}
            x0, fresh = float(ts[i]), True
            kept = [x for x in built if ts[near[0]] < x < ts[near[-1]] and x not in known]
            if not probe and len(kept) >= 2:  # (a refit with a new prior: solves, not builds)
                known.update({x: f(x) for x in kept})
                x0, fresh = min(known, key=known.get), False
            xatol = 0.1 * sig_grid if probe else max(1e-10 * (hi - lo), FIT_SIGMAS * sig_grid)
            pts = parabolic_search(f, x0, float(ts[near[0]]), float(ts[near[-1]]),
                                   step=min(sig_grid, 0.5 * dt), xatol=xatol, ftol=PROBE_FTOL if probe else FIT_FTOL,
                                   known=known, workers=workers, first_round=fresh,
                                   max_evals=len(known) + (PROBE_EVALS if probe else FIT_EVALS))
            x = min(pts, key=pts.get)
            return float(x), float(pts[x]), sig_grid

        # every basin the grid sees, not only the lowest point's: a narrow, deep minimum between
        # two grid points can sit below an end point that is the grid's lowest (on real galaxies
        # the evidence's fine bases give such wells; the lowest point alone ran fits to the range's end)
        # (the lowest point's basin to full precision, each other one probed and refined only if
        # deeper; one after another, each search's first pair side by side: beside each other
        # the lowest basin's search ran its first points one at a time)
        first, *others = grid_basins(vals)
        t, fmin, sig_grid = refine(first)
        for i in others:
            if refine(i, probe=True)[1] < fmin:
                t, fmin, sig_grid = min((t, fmin, sig_grid), refine(i), key=lambda r: r[1])
        if locate:
            return t
        # the stencil's half-width from the grid's curvature (minimise_parabolic's rule)
        k = OPTIMISER_CONSTANTS["curvature_step"]
        step = min(k * sig_grid, 0.5 * dt)
        for _ in range(3):  # a coarse grid overestimates sigma: shrink the stencil to it
            c = min(max(t, lo + step), hi - step)
            prefetch(c + step, c - step, *([] if c == t else [c]), compiled=True)
            h = (f(c + step) - 2 * (fmin if c == t else f(c)) + f(c - step)) / step**2
            if not (h > 0 and math.isfinite(h)) or step <= 1.5 * k * math.sqrt(2.0 / h):
                break
            step = k * math.sqrt(2.0 / h)
        res = self._value_memo[1].get(float(t))
        if res is None:  # (the best point's build is kept by best_fit's memo: no second one)
            res = self.evaluate(t)
        else:
            self._check(res.rcond)
        sigma = float(np.sqrt(2.0 / h)) if h > 0 and math.isfinite(h) else float("nan")

        def g(x, level=1.0):
            return value(x) - fmin - level

        def near_crossing(direction, step):
            """The crossing by the curve's own shape near ``t +- sigma``: the quadratic through
            ``(t, -1)`` and the value at ``t +- sigma`` predicts it, the value there brackets it
            with the first (or a secant step does), and brentq closes a bracket a few per cent of
            sigma wide in 1-3 steps -- ~4 evaluations where stepping by sigma took ~6.  None when
            the curve is not that near-quadratic (then :func:`crossing` steps out)."""
            def g_out(x):  # (headroom above theta_E, as crossing's steps take it)
                if direction > 0:
                    self._ensure_range(x, grow=1.5)
                return g(x)

            x1 = t + direction * step
            if x1 <= 0:
                return None
            g1 = g_out(x1)
            if not (math.isfinite(g1) and g1 > -1.0):
                return None
            x2 = t + direction * step / math.sqrt(1.0 + g1)
            if x2 <= 0 or x2 == x1:
                return None
            g2 = g_out(x2)
            if math.isfinite(g2) and g2 * g1 > 0 and g2 != g1:  # both on one side: a secant step past the root
                x3 = x2 - g2 * (x2 - x1) / (g2 - g1)
                x3 += 0.1 * (x3 - x2)
                if x3 <= 0 or direction * (x3 - t) <= 0:
                    return None
                x1, g1 = x3, g_out(x3)
            if not (math.isfinite(g1) and math.isfinite(g2) and g1 * g2 <= 0):
                return None
            return abs(brentq(g, min(x1, x2), max(x1, x2), xtol=1e-3 * step) - t)

        def crossing(direction, level=1.0):
            step = sigma if np.isfinite(sigma) else 0.1 * (hi - lo)
            if np.isfinite(sigma) and level == 1.0:
                found = near_crossing(direction, step)
                if found is not None:
                    return found
            gl = partial(g, level=level)
            a = t
            for k in range(1, 41):
                b = t + direction * k * step
                if direction < 0 and b <= 0:
                    b = 1e-6 * t
                    # Delta(-2 ln L) < 1 all the way to theta_E ~ 0: the lower error reaches zero
                    return t - brentq(gl, b, a, xtol=1e-3 * step) if gl(b) > 0 else t
                if direction > 0:  # headroom: one rebuild serves several steps
                    self._ensure_range(b, grow=1.5)
                if gl(b) > 0:
                    # the crossing to 0.1 % of the step (~sigma): errors are quoted to 2 digits
                    return abs(brentq(gl, min(a, b), max(a, b), xtol=1e-3 * step) - t)
                a = b
            return float("nan")

        # on the upper edge the minimum lies beyond the range: no upper crossing to look for
        # (searching would rebuild the fast path for ever larger theta_E to no purpose)
        upper_edge = at_bracket_edge(t, lo, hi) and t > 0.5 * (lo + hi)
        if upper_edge:
            err_plus, err_minus = float("nan"), crossing(-1)
        else:  # (side by side on the dense path; the fast path rebuilds itself in crossing(+1): one at a time)
            err_plus, err_minus = together([partial(crossing, +1), partial(crossing, -1)])
        # at an end of the range the data bound theta_E on one side only: the one-sided 95 % limit
        # where -2 ln L has risen LIMIT_DELTA above the end's value (if the minimum lies beyond the
        # end, its value is lower and the true limit tighter: this one is conservative)
        limit = None
        if at_bracket_edge(t, lo, hi):
            kind, d = ("lower", -1) if upper_edge else ("upper", +1)
            x = crossing(d, LIMIT_DELTA)
            limit = (kind, float(t + d * x) if math.isfinite(x) else float("nan"))
        dof = self.dof if getattr(self, "prior", None) is None else (lambda: self._dof_at(t))
        return FitResult(t, err_minus, err_plus, sigma, float(res.neg2lnl), float(res.chi2), dof, lo, hi, limit)

    def _dof_at(self, theta_e):
        """Degrees of freedom of the residual chi^2 at ``theta_E``."""
        return self.dof


def grid_basins(vals, most=MAX_BASINS):
    """Indices of the grid's local minima (an end point that is lower than its neighbour
    counts), the ``most`` lowest first; the lowest point always among them."""
    v = np.asarray(vals, float)
    n = v.size
    lower_left = np.r_[True, v[1:] < v[:-1]]
    lower_right = np.r_[v[:-1] <= v[1:], True]
    idx = np.flatnonzero(lower_left & lower_right & np.isfinite(v))
    idx = idx[np.argsort(v[idx], kind="stable")][:most]
    best = int(np.argmin(v)) if n else 0
    return [int(i) for i in idx] if best in idx else [best] + [int(i) for i in idx[: most - 1]]


def path_bytes(grid, basis, method, theta_e_max, instrument=None, lens_light=None, order=DEFAULT_ORDER,
               eps_max=DEFAULT_EPS):
    """Peak bytes of one likelihood build on ``method``'s path (what :class:`LensLikelihood`
    checks against the budget)."""
    if method == "fast" and (instrument is not None or lens_light is not None):
        from ..model.instrument import Instrument
        from .expansion_psf import convolved_bytes

        return convolved_bytes(instrument or Instrument(grid), basis, order, theta_e_max, eps_max)
    need = likelihood_bytes(grid, basis, method, theta_e_max, order, eps_max)
    if instrument is not None and method == "direct":
        need += through_bytes(instrument, basis.size)
    return need


def choose_method(grid, basis, theta_e_max, instrument=None, lens_light=None, budget=None, order=DEFAULT_ORDER,
                  eps_max=DEFAULT_EPS):
    """``(method, reason)``: the likelihood path for ``method="auto"``.  The fast series
    where it fits the memory budget and its exact near disc holds at most
    :data:`NEAR_FRACTION_MAX` of the pixels; else the dense path where it fits; else
    whichever fits; a :class:`~nsmass.errors.MemoryBudgetError` naming the knobs only when
    neither does."""
    budget = memory_budget() if budget is None else budget
    need = {m: path_bytes(grid, basis, m, theta_e_max, instrument, lens_light, order, eps_max) for m in METHODS}
    frac = near_count(grid, theta_e_max, basis, eps_max) / grid.npix
    fits = {m: need[m] <= budget for m in METHODS}
    gib = {m: need[m] / 2**30 for m in METHODS}
    if fits["fast"] and frac <= NEAR_FRACTION_MAX:
        return "fast", f"fast: its exact near disc is {frac:.0%} of the pixels, {gib['fast']:.2g} GiB"
    if fits["direct"]:
        why = (f"the fast path's near disc would be {frac:.0%} of the pixels" if fits["fast"] else
               f"the fast path would need {gib['fast']:.3g} GiB")
        return "direct", f"direct ({gib['direct']:.2g} GiB): {why}"
    if fits["fast"]:
        return "fast", f"fast ({gib['fast']:.2g} GiB): the dense path would need {gib['direct']:.3g} GiB"
    require_memory(min(need.values()), f"a {basis.kind} basis of {basis.size} shapelets on {grid.npix} pixels "
                   f"(fast path {gib['fast']:.3g} GiB, dense path {gib['direct']:.3g} GiB, theta_E <= "
                   f"{theta_e_max:g}\")", "lower n_max (--nmax), fit a smaller field or theta_E range, sample the PSF "
                   "coarser, or raise NSMASS_MEMORY_BUDGET", budget)


class LensLikelihood(ThetaFit):
    """-2 ln L(theta_E) of an :class:`~nsmass.observation.exposure.ImageData` for a point lens at
    ``lens_pix`` (pixels from the central pixel), shapelet coefficients marginalised.

    ``method="fast"`` (default): exact rows near the lens + far-field series, valid for
    ``theta_E <= theta_e_max`` (rebuilt automatically if asked beyond);
    ``"direct"``: the dense ``N_pix x K`` design matrix at every theta_E; ``"auto"``: the
    path :func:`choose_method` picks (``method`` then holds it, ``method_reason`` why).
    ``outside=True`` accepts a lens off the frame (one frame of several,
    :class:`~nsmass.inference.joint.JointLikelihood`).
    """

    def __init__(self, data, basis, lens_pix, *, prior_sigma=None, method="fast", theta_e_max=0.02,
                 order=DEFAULT_ORDER, eps_max=DEFAULT_EPS, budget=None, instrument=None, lens_light=None,
                 outside=False):
        if method not in METHODS + ("auto",):
            raise InputError(f"method must be one of {METHODS + ('auto',)}, got {method!r}")
        lens_light = None if lens_light in (None, "none") else lens_light
        if lens_light not in LENS_LIGHT:
            raise InputError(f"lens light must be 'none' or 'point', got {lens_light!r}")
        self.lens_light = lens_light
        if not isinstance(basis, ShapeletBasis):
            raise InputError("basis must be a nsmass.model.ShapeletBasis")
        self.data = data
        self.basis = basis
        self.grid = data.grid
        self.lens_pix = validate_lens(self.grid, lens_pix, inside=not outside)
        self.outside = bool(outside)
        self.zx, self.zy = self.grid.pix_to_arcsec(*self.lens_pix)
        self.prior_sigma = prior_sigma
        self.prior = prior_precision(prior_sigma, basis)
        if self.prior is not None and lens_light is not None:  # a flat prior on the lens's flux
            self.prior = jnp.concatenate([self.prior, jnp.zeros(1)])
        self.instrument = instrument_for(data, instrument)
        self.order = int(order)
        self.eps_max = float(eps_max)
        self.method_reason = f"{method}: as asked"
        if method == "auto":
            method, self.method_reason = choose_method(self.grid, basis, theta_e_max, self.instrument, lens_light,
                                                       budget, self.order, self.eps_max)
        self.method = method
        self.n_linear = basis.size + (lens_light is not None)
        self.dof = data.n_good - (self.n_linear + 1)
        self._budget = budget
        self._require(theta_e_max)
        if self.dof <= 0:
            raise InputError(
                f"{data.n_good} unmasked pixels cannot constrain {basis.size} coefficients + theta_E: lower n_max"
            )
        self._d = jnp.asarray(data.clean_image)
        self._w = jnp.asarray(data.weights)
        self._build(theta_e_max)

    # ------------------------------------------------------------------ build
    @property
    def _through_instrument(self):
        """The fast path goes through the instrument operator (a PSF, pixel integration or
        the lens's light): the convolved series of :mod:`~nsmass.inference.expansion_psf`."""
        return self.method == "fast" and (self.instrument is not None or self.lens_light is not None)

    def _require(self, theta_e_max):
        need = path_bytes(self.grid, self.basis, self.method, theta_e_max, self.instrument, self.lens_light, self.order,
                          self.eps_max)
        self._path_need = need
        require_memory(need, f"a {self.basis.kind} basis of {self.basis.size} shapelets (n_max={self.basis.n_max}) "
                             f"on {self.grid.npix} pixels ({self.method} path, theta_E <= {theta_e_max:g}\")",
                       "lower n_max, fit a smaller field or a smaller theta_E range", self._budget)

    def _build(self, theta_e_max):
        if not (math.isfinite(theta_e_max) and theta_e_max > 0):
            raise InputError(f"theta_E range must be finite and > 0 arcsec, got {theta_e_max!r}")
        self._require(theta_e_max)
        self.theta_e_max = float(theta_e_max)
        basis, zx, zy, prior = self.basis, self.zx, self.zy, self.prior
        d, w = self._d.ravel(), self._w.ravel()
        if self.method == "direct":
            # data enter as arguments: likelihoods of the same geometry share one compiled program
            self._core = _direct_core(self.grid, basis, zx, zy, self.instrument, self.lens_light)
            self._normal = _direct_normal(self.grid, basis, zx, zy, self.instrument, self.lens_light)
            self._args = (d, w, prior)
        elif self._through_instrument:
            from ..model.instrument import Instrument
            from .expansion_psf import convolved_series

            self.window, self.terms_fn = convolved_series(
                self.instrument or Instrument(self.grid), basis, zx, zy, order=self.order,
                theta_max=self.theta_e_max, eps_max=self.eps_max, lens_light=self.lens_light)
            self._core = _psf_fast_core(basis, self.lens_light)
            self._normal = _psf_fast_normal(basis, self.lens_light)
            self._args = (self.terms_fn(self._d, self._w), zx, zy, prior)
        else:
            r = near_radius(self.theta_e_max, basis.beta, basis.n_max, self.eps_max, pixscale=self.grid.pixscale)
            self.near_idx = near_pixels(self.grid, zx, zy, r)
            terms = expansion_terms(self._d, self._w, zx, zy, grid=self.grid, basis=basis, order=self.order,
                                    near_idx=self.near_idx, theta_max=self.theta_e_max)
            self._core = _fast_core(basis)
            self._normal = _fast_normal(basis)
            self._args = (terms, zx, zy, prior)
        core, args = self._core, self._args
        self._fn = lambda t: core(t, *args)
        self._f = lambda t: core(t, *args).neg2lnl
        if self.method == "direct":  # evaluations solve cached normal equations (inference.normals)
            key = (self._normal, normals.data_key(d, w))
            n, dt = self.n_linear, d.dtype
            # the solve compiles in the background while the first normal equations are built
            solve_key = ("solve", n, str(dt), None if prior is None else prior.shape)
            ahead.start(solve_key, _solve, jax.ShapeDtypeStruct((n, n), dt), jax.ShapeDtypeStruct((n,), dt),
                        jax.ShapeDtypeStruct((), dt), prior)

            def fn(t):
                A, P, dWd = self._cached_normal(key, t)
                ahead.wait(solve_key)
                return _solve(A, P, dWd, prior)

            self._fn = fn
            self._normal_key = key

    def _ensure_range(self, theta_max, grow=1.0):
        """Rebuild the fast path if ``theta_max`` is beyond its range; ``grow`` > 1 builds
        with headroom (``max(theta_max, grow x current)``) where more requests will follow."""
        if self.method == "fast" and theta_max > self.theta_e_max * (1 + 1e-12):
            self._build(max(theta_max, grow * self.theta_e_max))

    def _check(self, rcond):
        check_conditioning(rcond, beta=self.basis.beta, n_max=self.basis.n_max, pixscale=self.grid.pixscale,
                           field=max(self.grid.field))

    def _cached_normal(self, key, t):
        t = float(t)
        return normals.NORMALS.get(key + (t,), lambda: _jitted(self._normal)(_theta_arg(self._normal, t),
                                                                              *self._args))

    def _built_thetas(self):
        """The theta_E whose normal equations this likelihood's geometry and image keep (the dense
        path, :mod:`~nsmass.inference.normals`): a likelihood there costs a solve, not a build."""
        key = getattr(self, "_normal_key", None)
        if self.method != "direct" or key is None:
            return []
        return [k[-1] for k in normals.NORMALS.keys() if k[:-1] == key]

    def normal_at(self, theta_e):
        """``(A, P, d'Wd)`` at ``theta_E`` (numpy; no prior in ``A``): the normal equations of
        this likelihood's design (the dense path's are kept, :mod:`~nsmass.inference.normals`)."""
        t = float(self._check_theta(theta_e)[0])
        self._ensure_range(t)
        if self.method == "direct":
            v = self._cached_normal(self._normal_key, t)
        else:
            v = _jitted(self._normal)(_theta_arg(self._normal, t), *self._args)
        return tuple(np.asarray(x) for x in v)

    def n_effective(self, theta_e):
        """Linear amplitudes the data determine at ``theta_E``: ``K - tr(Lambda C)``
        (``C = (A + Lambda)^-1``; MacKay 1992's gamma), ``K`` with a flat prior."""
        if self.prior is None:
            return float(self.n_linear)
        return effective_parameters(self.normal_at(theta_e)[0], self.prior)

    def _dof_at(self, theta_e):
        """``N_good - gamma - 1``: a prior's suppressed amplitudes do not use up degrees of freedom."""
        return self.dof if self.prior is None else float(self.data.n_good - self.n_effective(theta_e) - 1)

    def misfit(self, fit, fraction=NEAR_INFORMATION):
        """The residual test near the lens, where theta_E is measured, for a
        :class:`FitResult` of this likelihood: the pixels that hold ``fraction`` of the Fisher
        information on theta_E (``w (dm/dtheta_E)^2``, the model's derivative at the fitted
        amplitudes by central differences) and the residual chi^2 over them, against its
        share of the fit's dof (``n_near dof / N_good``), in sigma (:func:`chi2_sigma`).
        The amplitudes at the fit (:meth:`amplitudes`: on the dense path its kept normal
        equations), then three model images of them (:func:`~nsmass.model.image.telescope_image`,
        one pass through the telescope each, not a design of K columns)."""
        t = float(fit.theta_e)
        h = 1e-3 * t
        a = jnp.asarray(self.amplitudes(t)[0])
        image = _model_image(self.grid, self.basis, self.zx, self.zy, self.instrument, self.lens_light)
        m, mp, mm = (np.asarray(image(jnp.asarray(x), a)) for x in (t, t + h, t - h))
        w, d = np.asarray(self._w).ravel(), np.asarray(self._d).ravel()
        return near_lens_misfit(d, w, m.ravel(), ((mp - mm) / (2 * h)).ravel(), fit.dof, self.data.n_good, self.grid,
                                self.zx, self.zy, fraction)

    @staticmethod
    def misfit_problems(m):
        """The warning of a :meth:`misfit` result (empty when not significant)."""
        return misfit_problems(m, "try --source auto")


    # ------------------------------------------------------------------ public
    def _dense_design(self, t):
        """The dense model design ``L`` (N_pix, K[+1]) at ``theta_E = t``, numpy (memory checked)."""
        require_memory(likelihood_bytes(self.grid, self.basis, "direct")
                       + (0 if self.instrument is None else through_bytes(self.instrument, self.basis.size)),
                       f"the dense design of {self.n_linear} amplitudes on {self.grid.npix} pixels",
                       "lower n_max or fit a smaller field", self._budget)
        design = _direct_design(self.grid, self.basis, self.zx, self.zy, self.instrument, self.lens_light)
        return np.asarray(design(jnp.asarray(t)))

    def _dense_normal(self, L):
        """``(A, P) = (L^T W L, L^T W d)`` of this exposure for a dense design ``L`` (numpy, no prior)."""
        w, d = np.asarray(self._w).ravel(), np.asarray(self._d).ravel()
        return L.T @ (L * w[:, None]), L.T @ (w * d)

    def _amplitudes_of(self, L):
        """``(a_hat, C)`` of the data given a dense design ``L``."""
        A, P = self._dense_normal(L)
        return solve_dense(A, P, self.prior)

    def amplitudes(self, theta_e):
        """Best-fit linear amplitudes at ``theta_E`` and their covariance (conditional on
        theta_E): ``(a_hat (K[+1],), C (K[+1], K[+1]))``; with lens light the last entry
        is the lens's flux [photons].  Exact on either path: the dense path's normal
        equations (kept, :mod:`~nsmass.inference.normals`), on the fast path a dense design."""
        t = float(self._check_theta(theta_e)[0])
        if self.method == "direct":
            A, P, _ = self.normal_at(t)
            return solve_dense(A, P, self.prior)
        return self._amplitudes_of(self._dense_design(t))

    def lens_flux(self, theta_e, sigma_theta=None):
        """``(flux, error)`` of the lens's own light [photons] at ``theta_E``, the shapelet
        coefficients marginalised; needs ``lens_light="point"``.

        The error is the conditional one ``sqrt(C_FF)``, plus, given the theta_E error
        ``sigma_theta``, the part that theta_E's uncertainty carries into the flux
        (``(dF/dtheta_E)^2 sigma_theta^2``, the slope by central differences): the
        Gaussian marginal of the joint (theta_E, flux) posterior."""
        if self.lens_light is None:
            raise InputError("this likelihood has no lens light: build it with lens_light='point'")
        return amplitude_with_theta_error(self.amplitudes, -1, theta_e, sigma_theta)

    def _twin(self, image, theta_e_max=None):
        """This likelihood for another ``image``: the same basis, lens, operator, weights,
        mask, prior and path."""
        from dataclasses import replace

        return LensLikelihood(replace(self.data, image=image), self.basis, self.lens_pix,
                              prior_sigma=self.prior_sigma, method=self.method,
                              theta_e_max=theta_e_max or self.theta_e_max, order=self.order, eps_max=self.eps_max,
                              budget=self._budget, instrument=self.instrument, lens_light=self.lens_light,
                              outside=self.outside)

    def noise_free_refit(self, theta_e, lo, hi):
        """Best fit (a :class:`FitResult`) of the noise-free image of this likelihood's own
        best model at ``theta_E`` -- its amplitudes there, through the same operator, with
        the same weights, mask and prior.

        ``refit.theta_e - theta_E`` is the estimator's own bias at this configuration: the
        model is in the basis and the operator by construction, so the residual chi^2 is
        lowest exactly at ``theta_E`` and the shift is the marginal likelihood's Occam term
        (``ln det A(theta_E)`` in -2 ln L), to first order ``-(d ln det A/d theta_E) sigma^2 / 2``.
        Through a PSF that blurs the lensing signal it grows to a sizeable part of sigma
        (docs/reproduction/telescope.md).  Evaluated at the biased best fit rather than at
        the truth it is a lower estimate when the bias falls with theta_E, as it does there."""
        L = self._dense_design(float(self._check_theta(theta_e)[0]))
        model = (L @ self._amplitudes_of(L)[0]).reshape(self.grid.shape)  # one dense build serves both
        twin = self._twin(model, max(self.theta_e_max, hi))
        return twin.best_fit(lo, hi)


def near_lens_misfit(d, w, m, g, dof, n_good, grid, zx, zy, fraction=NEAR_INFORMATION):
    """The residual test near the lens (:meth:`LensLikelihood.misfit`'s rule, for any source
    model): data ``d``, weights ``w``, model image ``m`` and its theta_E derivative ``g`` (all
    (N_pix,)), the fit's ``dof`` of ``n_good`` good pixels.  The pixels that hold ``fraction``
    of the Fisher information ``w g^2``; their residual chi^2 against its share of the dof."""
    info = w * g * g
    order = np.argsort(-info)
    n = int(np.searchsorted(np.cumsum(info[order]) / info.sum(), fraction)) + 1
    sel = order[:n]
    r = d - m
    chi2 = float(np.sum(w[sel] * r[sel] ** 2))
    nu = n * dof / n_good
    xx, yy = grid.coordinates()
    radius = float(np.max(np.hypot(xx.ravel()[sel] - zx, yy.ravel()[sel] - zy))) / grid.pixscale
    z = chi2_sigma(chi2, nu)
    return {"rule": f"pixels holding {fraction:.0%} of the Fisher information on theta_E; residual chi^2 against "
                    f"its share of the dof; warn above {MISFIT_SIGMA:g} sigma",
            "npix": n, "radius_pix": radius, "chi2": chi2, "dof": nu, "reduced_chi2": chi2 / nu, "sigma": z,
            "significant": bool(math.isfinite(z) and z > MISFIT_SIGMA)}


def misfit_problems(m, advice):
    """The warning of a :func:`near_lens_misfit` result (empty when not significant), ending
    with ``advice``."""
    if not m["significant"]:
        return []
    return [f"the residuals near the lens are significant: chi^2 = {m['chi2']:.1f} over {m['dof']:.0f} dof in the "
            f"{m['npix']} pixels that hold {NEAR_INFORMATION:.0%} of the theta_E information (within "
            f"{m['radius_pix']:.1f} pixels of the lens) is {m['sigma']:.1f} sigma high (rule: > {MISFIT_SIGMA:g} "
            f"sigma): the source model puts unmodelled structure into theta_E there -- {advice}"]


def chi2_problems(chi2, dof, advice):
    """The whole image's chi^2 rules (:data:`MISFIT_SIGMA` either way): a chi^2 too high says the
    model does not hold the data (``advice`` ends the line); one too low, that the variance
    overstates the noise or the image is not photon counts (a constant, a model image), so the
    errors mean nothing."""
    z = chi2_sigma(chi2, dof)  # (-inf where chi^2 is ~0: its lower tail underflows)
    if math.isnan(z):
        return []
    if z > MISFIT_SIGMA:
        return [f"the model does not hold the data: reduced chi^2 = {chi2 / dof:.4f} over {dof:.0f} dof is {z:.1f} "
                f"sigma above 1 (rule: > {MISFIT_SIGMA:g} sigma); theta_E and its error are not to be trusted -- "
                f"{advice}"]
    if z < -MISFIT_SIGMA:
        below = f"{-z:.1f} sigma" if math.isfinite(z) else "immeasurably far"
        return [f"the residuals are far smaller than the VARIANCE says: reduced chi^2 = {chi2 / dof:.3g} over "
                f"{dof:.0f} dof is {below} below 1 (rule: > {MISFIT_SIGMA:g} sigma): the variance overstates "
                "the noise, or the image is not photon counts of a galaxy (a constant, a noise-free model?); "
                "theta_E's errors mean nothing here"]
    return []


def limit_text(limit, fmt=".6g", unit='"'):
    """``theta_E < X" (95 %, one-sided)`` (or ``>``) for a ``limit95`` dict ``{"kind", "theta_e"}``
    as the JSON holds it, else ``""`` (None, or no finite value)."""
    if limit is None or limit.get("theta_e") is None or not math.isfinite(limit["theta_e"]):
        return ""
    return f"theta_E {'<' if limit['kind'] == 'upper' else '>'} {limit['theta_e']:{fmt}}{unit} (95 %, one-sided)"
