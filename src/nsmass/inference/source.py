r"""The source model chosen by the data: shapelet scale, order and prior by the evidence.

With the order-law prior of :class:`~nsmass.model.source_prior.OrderPrior` the shapelet
coefficients are proper Gaussians, so the marginal likelihood of
:mod:`~nsmass.inference.marginal` is the evidence ``Z`` of the source model::

    -2 ln Z = d'Wd - P'CP + ln det(A + Lambda) - ln det Lambda    (+ data constant)

and models of different ``beta``, ``n_max``, ``amplitude`` and ``decay`` compare directly
(with the paper's flat prior ``ln det Lambda`` is infinite and only equal-``n_max`` models
compare).  :func:`choose_source` maximises ``Z`` at a pilot theta_E:

* ``amplitude``, ``decay``: L-BFGS-B on ``(ln amplitude, decay)`` with the exact gradient
  ``d(-2 ln Z)/d lambda_k = a_k^2 + C_kk - 1/lambda_k`` (``a = C P``, ``C = (A+Lambda)^-1``);
* ``beta``: on ``ln beta``, Brent's bounded search for the first rung, parabolic steps from
  the neighbouring rung's beta for the others
  (:func:`~nsmass.inference.optimize.parabolic_search`); the normal equations from the dense
  design through the telescope with ``beta`` traced (one compilation serves every beta and
  every n_max);
* ``n_max``: up a ladder (6, 10, ..., 30) until ``-2 ln Z`` gains less than
  :data:`STOP_GAIN` (a Bayes factor of e^5) or the memory budget or the pixel count stops it.
  Each rung is built once, at the beta of its neighbour (the pilot's of the same n_max, else
  the rung below's; the optimum moves by 0.02-0.09 in ln beta between rungs): that value is an
  upper bound on the rung's ``-2 ln Z``, and a rung that gains ``STOP_GAIN`` on it climbs on.
  The rungs built once at one beta share one build, of the highest admissible rung (the
  triangular basis is nested: a rung's normal equations are the leading block of those of
  every rung above it; the square one is not, and builds each).
  Beta is searched where the rule is in doubt (a gain short of ``STOP_GAIN`` there: then for
  both rungs, and the gain taken again), for the rung chosen and for the rung below it while
  that one was built once only (an upper bound can be far above the optimum where the
  evidence is sharp in beta) -- one build for most rungs instead of ~6 (the candidates'
  ``searched`` says which).

The basis is the triangular set (``n1 + n2 <= n_max``): the prior is a law in the total
order, and the square set's corner (orders up to ``2 n_max``) would be prior-suppressed
columns at twice the cost.  Every optimisation that stops on a bound is reported, never
taken silently for a maximum.
"""

import math
from dataclasses import dataclass, field
from functools import lru_cache, partial
from itertools import takewhile

import jax
import jax.numpy as jnp
import numpy as np
from scipy.linalg import cho_solve, cholesky, get_lapack_funcs
from scipy.optimize import minimize, minimize_scalar

from ..errors import InputError
from ..memory import memory_budget
from ..model.core.lens import deflect
from ..model.core.shapelets import shapelet_basis
from ..model.design import DESIGN_CHUNK, design_bytes, lensed_columns, through_bytes, through_instrument
from ..model.pixels import validate_lens
from ..model.shapelets import ShapeletBasis
from ..model.source_prior import DECAY_RANGE, OrderHyperprior, OrderPrior
from .optimize import parabolic_search
from .parallel import build_workers, side_by_side

__all__ = ["SOURCES", "SourceChoice", "choose_source", "refine_choice", "optimise_order_prior", "order_prior_neg2lnz",
           "NMAX_LADDER", "DECAY_BOUNDS", "STOP_GAIN"]

# patch: auto plus a local GP patch (inference.local_source); pixels: a pixelated source plane
# with an evidence-set regularisation (inference.pixel_source)
SOURCES = ("auto", "patch", "pixels", "shapelets")
NMAX_LADDER = (6, 10, 14, 18, 22, 26, 30)
DECAY_BOUNDS = DECAY_RANGE  # (0, 3): the hyperprior's too (nsmass.model.source_prior)
AMPLITUDE_BOUNDS = (1e-3, 1e2)  # times the largest coefficient fitted alone
STOP_GAIN = 10.0  # -2 ln Z gain below which the n_max ladder stops (Bayes factor e^5)
FACTOR_NMAX = NMAX_LADDER[-1]  # the shared normal-equation program's factors go this far (normal_at_beta)
BETA_XATOL = 0.01  # in ln beta
# a rung's beta is searched from its neighbour's, within +-WARM_WINDOW in ln beta of it
# (parabolic_search): the optimum moves by 0.02-0.09 between rungs (AEGIS images through the
# 30-m H PSF, 41 x 41 and 71 x 71), where Brent's first points on a window lie far from it
WARM_WINDOW = 0.5
BETA_STEP = 0.05  # the parabolic search's first step in ln beta (parabolic_search)
BETA_FTOL = 0.5  # ... and the -2 ln Z its last vertex may still promise (of STOP_GAIN 10)
REFIT_AMPLITUDE, REFIT_DECAY = 0.05, 0.02  # the prior "moved" at the fitted theta_E: refit (refine_choice)


# --------------------------------------------------------------------------- the evidence
def order_prior_neg2lnz(A, P, dWd, lam):
    """``(-2 ln Z, gradient in lambda)`` for the normal equations ``A``, ``P``, ``d'Wd``
    (numpy) and the prior precisions ``lam`` (K,; 0 = a flat prior on that amplitude,
    e.g. the lens's flux, left out of ``ln det Lambda`` and of the gradient)."""
    lam = np.asarray(lam, float)
    M = A + np.diag(lam)
    s = 1.0 / np.sqrt(np.diag(M))
    # (scipy's LAPACK throughout: numpy's is another OpenBLAS, whose threads spin against these)
    c = cholesky(M * s[:, None] * s[None, :], lower=True, check_finite=False)  # (raises LinAlgError)
    a = s * cho_solve((c, True), s * P, check_finite=False)
    # diag C from the triangular inverse (C = S c^-T c^-1 S: column sums of squares), a third of
    # the inverse's flops: on 496 coefficients this was most of the prior's optimisation
    ci, info = _trtri(c, lower=1)
    if info:
        raise np.linalg.LinAlgError("singular Cholesky factor in the evidence")
    diag_c = s * s * np.einsum("ki,ki->i", ci, ci)
    free = lam > 0
    logdet = 2.0 * np.sum(np.log(np.diag(c))) + np.sum(np.log(np.diag(M)))
    val = dWd - P @ a + logdet - np.sum(np.log(lam[free]))
    grad = np.where(free, a * a + diag_c - 1.0 / np.where(free, lam, 1.0), 0.0)
    return float(val), grad


def _trtri(c, lower):
    return get_lapack_funcs("trtri", (c,))(c, lower=lower)


def _precisions(u, decay, log1n, n_flat):
    lam = np.exp(-2.0 * u + 2.0 * decay * log1n)
    return np.concatenate([lam, np.zeros(n_flat)])


def optimise_order_prior(A, P, dWd, basis, *, amplitude_bounds=None, decay_bounds=DECAY_BOUNDS, start=None):
    """Maximise the evidence over the order-law prior at fixed normal equations.

    ``A``, ``P`` may carry extra trailing amplitudes beyond ``basis.size`` (the lens's
    light): they keep a flat prior.  ``amplitude_bounds`` [count arcsec] default from the
    data: ``AMPLITUDE_BOUNDS`` times ``max_k |P_k| / A_kk`` (the largest coefficient's
    scale, each fitted alone); ``start`` an :class:`OrderPrior` to start from (else a
    coarse grid over the bounds).  Returns ``(OrderPrior, -2 ln Z, bounds_hit)``,
    ``bounds_hit`` naming every hyperparameter that ended on a bound."""
    A, P = np.asarray(A, float), np.asarray(P, float)
    K = basis.size
    n_flat = len(P) - K
    log1n = OrderHyperprior.log1n(basis)
    if amplitude_bounds is None:
        scale = float(np.max(np.abs(P[:K]) / np.diag(A)[:K]))
        amplitude_bounds = (AMPLITUDE_BOUNDS[0] * scale, AMPLITUDE_BOUNDS[1] * scale)
    ulo, uhi = (math.log(v) for v in amplitude_bounds)
    dlo, dhi = decay_bounds

    def f(p):
        lam = _precisions(p[0], p[1], log1n, n_flat)
        try:
            v, g = order_prior_neg2lnz(A, P, dWd, lam)
        except np.linalg.LinAlgError:
            return np.inf, np.zeros(2)
        g = g[:K] * lam[:K]
        return v, np.array([-2.0 * g.sum(), 2.0 * np.dot(g, log1n)])

    if start is None:
        # a coarse start: the evidence in (ln amplitude, decay) is smooth but can be flat far out
        grid = [(u, dd) for u in np.linspace(ulo, uhi, 7) for dd in np.linspace(dlo, dhi, 4)]
        x0 = min(grid, key=lambda p: f(p)[0])
    else:  # a neighbouring optimum (the previous beta or theta_E)
        x0 = (min(max(math.log(start.amplitude), ulo), uhi), min(max(start.decay, dlo), dhi))
    r = minimize(f, x0, jac=True, method="L-BFGS-B", bounds=[(ulo, uhi), (dlo, dhi)],
                 options={"ftol": 1e-12, "gtol": 1e-6, "maxiter": 200})
    u, dec = (float(v) for v in r.x)
    hit = []
    if min(u - ulo, uhi - u) < 1e-3:
        hit.append(f"amplitude at the bound {math.exp(u):.3g} of [{amplitude_bounds[0]:.3g}, "
                   f"{amplitude_bounds[1]:.3g}] count arcsec")
    if min(dec - dlo, dhi - dec) < 1e-3:
        hit.append(f"decay at the bound {dec:.3g} of [{dlo:g}, {dhi:g}]")
    return OrderPrior(math.exp(u), dec), float(r.fun), hit


# --------------------------------------------------------------------------- normal equations
def normal_at_beta(beta, x, y, d, w, zx, zy, theta_e, point, *, n1, n2, n_max, instrument=None, patch=None):
    """``(A, P, d'Wd)`` of the dense design through the telescope, ``beta`` traced: one
    compilation serves every beta.  ``x, y``: pixel centres (no instrument) or the
    instrument's sub-pixels; ``point``: the lens's light column (N,) or None; ``patch``: a
    :class:`~nsmass.model.source_grid.NodeGrid` whose B-spline columns follow the shapelets'
    (:mod:`~nsmass.inference.local_source`), or None.

    Called on concrete arrays through an instrument (the evidence's rungs, a dense fit's
    builds) it runs two programs: the columns through the telescope, from the lensed
    per-axis shapelet factors up to :data:`FACTOR_NMAX` (the recurrence's low orders do not
    depend on its top), :data:`~nsmass.model.design.DESIGN_CHUNK` at a time with the orders
    traced -- one program for every rung of the ladder and the fit, where one per n_max
    compiled ~1 s each -- and their products (one per K).  Traced inside another program (a
    joint fit's core) it is that one program."""
    if instrument is None or patch is not None or any(
            isinstance(v, jax.core.Tracer) for v in (beta, x, y, d, w, zx, zy, theta_e, point)):
        return _normal_one_program(beta, x, y, d, w, zx, zy, theta_e, point, n1=n1, n2=n2, n_max=n_max,
                                   instrument=instrument, patch=patch)
    i1, i2, nb = _blocks(n1, n2)
    cols = _lensed_through(beta, x, y, zx, zy, theta_e, i1, i2, nb, shape=instrument.sub_shape,
                           n_top=max(int(n_max), FACTOR_NMAX), instrument=instrument)
    return _products(cols, point, d, w, K=len(n1))


@partial(jax.jit, static_argnames=("shape", "n_top", "instrument"))
def _lensed_through(beta, x, y, zx, zy, theta_e, i1, i2, nb, *, shape, n_top, instrument):
    """The first ``nb`` blocks of columns (orders ``i1[b], i2[b]``, traced) through the
    telescope, in a ``(blocks x chunk, N_pix)`` buffer (the rest zero): the per-axis factors of
    the shapelets at the lensed sub-pixels (:func:`~nsmass.model.design.lensed_columns`'s)
    up to ``n_top``, then a loop over blocks whose buffers are reused (separate calls per
    block allocated them afresh: 5x the system time on 71 x 71)."""
    px, py, at_lens = (v.reshape(shape) for v in deflect(x, y, zx, zy, theta_e * theta_e))
    n_blocks, chunk = i1.shape
    columns = lensed_columns(px, py, at_lens, beta, i1.ravel(), i2.ravel(), n_top)

    def block(b, out):
        cols = instrument.apply(columns(b * chunk + jnp.arange(chunk))).reshape(chunk, -1)
        return jax.lax.dynamic_update_slice(out, cols, (b * chunk, 0))

    out = jnp.zeros((n_blocks * chunk, instrument.grid.npix), px.dtype)
    return jax.lax.fori_loop(0, nb, block, out)


@lru_cache(maxsize=64)
def _nested(kind, n, m):
    """Whether the ``kind`` basis of ``n_max = n`` is the first of ``n_max = m``'s orders (the
    triangular set's are; the square set's are not)."""
    a, b = ShapeletBasis(1.0, n, kind).indices, ShapeletBasis(1.0, m, kind).indices
    return all(np.array_equal(x, y[:x.size]) for x, y in zip(a, b))


@lru_cache(maxsize=64)
def _blocks(n1, n2, chunk=DESIGN_CHUNK):
    """The orders in blocks of ``chunk`` (the last padded with the last order), as many
    blocks as the ladder's top rung needs (one program for every rung): ``(i1, i2, nb)``,
    ``nb`` the blocks these orders fill."""
    K = len(n1)
    nb = -(-K // chunk)
    n_blocks = max(nb, -(-ShapeletBasis(1.0, FACTOR_NMAX, "triangular").size // chunk))
    i = np.minimum(np.arange(n_blocks * chunk), K - 1).reshape(-1, chunk)
    return jnp.asarray(np.asarray(n1)[i]), jnp.asarray(np.asarray(n2)[i]), nb


@partial(jax.jit, static_argnames=("K",))
def _products(cols, point, d, w, *, K):
    return _normal_products(cols[:K].T, point, d, w)


def _normal_products(L, point, d, w):
    """``(A, P, d'Wd)`` of a design ``L`` (N_pix, K), the lens light's column ``point`` appended."""
    if point is not None:
        L = jnp.concatenate([L, point[:, None]], axis=1)
    Lw = L * w[:, None]
    return L.T @ Lw, Lw.T @ d, jnp.sum(w * d * d)


@partial(jax.jit, static_argnames=("n1", "n2", "n_max", "instrument", "patch"))
def _normal_one_program(beta, x, y, d, w, zx, zy, theta_e, point, *, n1, n2, n_max, instrument=None, patch=None):
    """:func:`normal_at_beta` as one program (no instrument, a patch, or traced)."""
    px, py, at_lens = deflect(x, y, zx, zy, theta_e * theta_e)
    if instrument is None:
        L = shapelet_basis(px, py, beta, np.asarray(n1), np.asarray(n2), n_max)
        if patch is not None:
            L = jnp.concatenate([L, patch.evaluate(px, py)], axis=1)
        L = jnp.where(at_lens[:, None], 0.0, L)
    else:  # the shapelets through the telescope in blocks of columns (model.design.DESIGN_CHUNK)
        shape = instrument.sub_shape
        px, py, at_lens = (v.reshape(shape) for v in (px, py, at_lens))
        L = through_instrument(instrument, lensed_columns(px, py, at_lens, beta, n1, n2, n_max), len(n1))
        if patch is not None:
            B = jnp.where(at_lens.ravel()[:, None], 0.0, patch.evaluate(px.ravel(), py.ravel()))
            Kp = B.shape[-1]
            L = jnp.concatenate([L, instrument.apply(B.T.reshape((Kp,) + shape)).reshape(Kp, -1).T], axis=1)
    return _normal_products(L, point, d, w)


def normal_static(basis, instrument=None, **extra):
    """:func:`normal_at_beta`'s static arguments for ``basis`` (its orders and n_max; beta is
    traced, so one program serves every beta of that n_max) through ``instrument``."""
    n1, n2 = basis.indices
    return dict(n1=tuple(int(i) for i in n1), n2=tuple(int(i) for i in n2), n_max=int(basis.n_max),
                instrument=instrument, **extra)


@dataclass
class SourceChoice:
    """What the evidence chose: the basis, its prior and the table of candidates."""

    basis: ShapeletBasis
    prior: OrderPrior
    neg2lnz: float
    theta_pilot: float
    candidates: list = field(default_factory=list)  # one dict per (n_max) rung, its best beta and prior
    warnings: list = field(default_factory=list)
    stopped: str = ""  # why the n_max ladder stopped

    @property
    def prior_sigma(self):
        return self.prior.sigma(self.basis)

    def summary(self):
        b, p = self.basis, self.prior
        return (f"shapelets with an order-law prior chosen by the evidence: n_max = {b.n_max} ({b.kind}, {b.size} "
                f"coefficients), beta = {b.beta:.4g}\", amplitude = {p.amplitude:.3g}, decay = {p.decay:.3g} "
                f"(-2 ln Z = {self.neg2lnz:.2f} at theta_E = {self.theta_pilot:.4g}\"; {self.stopped})")

    def to_dict(self):
        return {"source": "shapelets-prior", "nmax": self.basis.n_max, "beta": self.basis.beta,
                "basis": self.basis.kind, "prior": self.prior.to_dict(), "neg2lnz": self.neg2lnz,
                "theta_pilot": self.theta_pilot, "candidates": self.candidates, "stopped": self.stopped,
                "warnings": self.warnings}


def _source_setup(data, lens_pix, instrument, lens_light):
    from ..model.instrument import instrument_for

    g = data.grid
    px, py = validate_lens(g, lens_pix)
    zx, zy = g.pix_to_arcsec(px, py)
    inst = instrument_for(data, instrument)
    xx, yy = g.coordinates() if inst is None else inst.sub_coordinates()
    point = None
    if lens_light is not None:
        from ..model.instrument import Instrument

        point = jnp.asarray(np.asarray((inst or Instrument(g)).point_source(zx, zy)).ravel())
    args = (jnp.asarray(xx.ravel()), jnp.asarray(yy.ravel()), jnp.asarray(data.clean_image.ravel()),
            jnp.asarray(data.weights.ravel()), zx, zy)
    return inst, args, point


def _rung_bytes(data, inst, K):
    if inst is None:
        return design_bytes(data.grid.npix, K)
    return design_bytes(data.grid.npix, K) + through_bytes(inst, K)


def choose_source(data, lens_pix, theta_e, *, instrument=None, lens_light=None, n_max=None, beta=None,
                  beta_bounds=None, decay_bounds=DECAY_BOUNDS, kind="triangular", theta_range=None, progress=False,
                  budget=None, normal=None):
    """Maximise the evidence over ``beta``, ``n_max`` and the order-law prior at the pilot
    ``theta_e`` [arcsec] (see the module docstring).  ``n_max``/``beta`` given: held fixed.
    ``beta_bounds`` default ``(pixel, field / 2)``.  ``theta_range`` ``(lo, hi)``: first move
    the pilot to the evidence's best theta_E in that range for the ladder's second rung
    (cheap, and the hyperparameters then belong to the fitted theta_E).  ``normal``: the
    normal equations ``(A, P, d'Wd)`` of that basis at ``theta_e`` when ``n_max`` and
    ``beta`` are given (a likelihood's own, :meth:`~nsmass.inference.fit.LensLikelihood.normal_at`:
    no build).  Returns a :class:`SourceChoice`."""
    from tqdm.auto import tqdm

    if not (np.isfinite(theta_e) and theta_e > 0):
        raise InputError(f"theta_E must be > 0 arcsec, got {theta_e!r}")
    g = data.grid
    blo, bhi = beta_bounds if beta_bounds is not None else (g.pixscale, 0.5 * max(g.field))
    if not (0 < blo < bhi):
        raise InputError(f"the beta range must satisfy 0 < lo < hi arcsec, got [{blo:g}, {bhi:g}]")
    dlo, dhi = decay_bounds
    if not (np.isfinite(dlo) and np.isfinite(dhi) and dlo < dhi):
        raise InputError(f"the prior decay range must satisfy lo < hi, got [{dlo:g}, {dhi:g}]")
    if normal is not None and (n_max is None or beta is None):
        raise InputError("normal equations serve a fixed basis: give n_max and beta with them")
    inst, args, point = _source_setup(data, lens_pix, instrument, lens_light)
    ladder = NMAX_LADDER if n_max is None else (int(n_max),)
    budget = memory_budget() if budget is None else budget

    ticks = []  # progress callbacks of each build (the pilot's bar)

    def admissible(n, done):
        """None if rung ``n`` runs after ``done`` rungs, else why not ('pixels', 'memory')."""
        K = ShapeletBasis(blo, n, kind).size
        if n_max is None and done and 3 * K > data.n_good:
            return "pixels"
        return "memory" if _rung_bytes(data, inst, K) > budget else None

    shared = {}  # (beta, theta) -> (K, (A, P, d'Wd)) of a build made for the rungs above it too

    def normal_of(n, b, theta, n_build=None):
        """``(A, P, d'Wd)`` of rung ``n`` at ``(b, theta)``: the leading block of a larger rung's
        built there (the triangular basis is nested: rung n's orders are the first of every rung
        above it), else a build -- of rung ``n_build`` when given (>= n; kept for the rungs above)."""
        K = ShapeletBasis(blo, n, kind).size
        key = (f"{b:.12e}", float(theta))
        got = shared.get(key)
        if got is None or got[0] < K:
            st = normal_static(ShapeletBasis(blo, n if n_build is None else n_build, kind), inst)
            built = tuple(np.asarray(v) for v in normal_at_beta(b, *args, float(theta), point, **st))
            got = (len(st["n1"]), built)
            if n_build is not None and n_build != n:
                shared.clear()  # (only the latest: the ladder's next rungs are built once at this beta)
                shared[key] = got
        Kb, (A, P, dWd) = got
        if Kb == K:
            return A, P, dWd
        idx = np.r_[np.arange(K), np.arange(Kb, A.shape[0])]  # (and the lens light's column, last)
        return A[np.ix_(idx, idx)], P[idx], dWd

    def rung(n, theta, near=None, once=None, workers=1, n_build=None):
        """Best beta and prior for n_max = n at theta: ``(row, warnings)``.  ``near``: a row
        whose beta the search starts from (:func:`~nsmass.inference.optimize.parabolic_search`;
        its value serves when it is this rung's at this theta) and whose prior starts the
        prior's.  ``once``: a beta [arcsec] at which the rung is evaluated alone, not searched
        (the row's ``searched`` false), from a build of rung ``n_build`` when given (the rungs
        above will be built once at the same beta: one build serves them all).  ``workers``:
        builds side by side within the search."""
        probe = ShapeletBasis(blo, n, kind)
        memo, last = {}, [near["prior"] if near else None]

        def at_beta(logb, n_build=None):
            b = float(np.exp(logb))
            built = normal if normal is not None else normal_of(n, b, theta, n_build)
            A, P, dWd = (np.asarray(v) for v in built)
            prior, v, hit = optimise_order_prior(A, P, float(dWd), ShapeletBasis(b, n, kind), decay_bounds=(dlo, dhi),
                                                 start=last[0])
            if hit and last[0] is not None:  # a warm start can stall on a bound: look again from the grid
                prior, v, hit = optimise_order_prior(A, P, float(dWd), ShapeletBasis(b, n, kind),
                                                     decay_bounds=(dlo, dhi))
            memo[logb] = (b, prior, v, hit)
            last[0] = prior
            for tick in ticks:
                tick()
            return v

        warns = []
        if beta is not None or once is not None:
            lb = math.log(beta if beta is not None else once)
            at_beta(lb, n_build if beta is None else None)
        else:
            lo_, hi_ = math.log(blo), math.log(bhi)
            if near is not None:  # the optimum moves little between rungs: search about the last one
                lb0 = math.log(near["beta"])
                known = {}
                if near["nmax"] == n and near["theta"] == theta:  # (this rung's own value at lb0)
                    known = {lb0: near["neg2lnz"]}
                    memo[lb0] = (near["beta"], near["prior"], near["neg2lnz"], near["hit"])
                parabolic_search(at_beta, lb0, max(lo_, lb0 - WARM_WINDOW), min(hi_, lb0 + WARM_WINDOW),
                                 step=BETA_STEP, xatol=BETA_XATOL, ftol=BETA_FTOL, known=known, workers=workers)
            else:
                minimize_scalar(at_beta, bounds=(lo_, hi_), method="bounded", options={"xatol": BETA_XATOL})
            lb = min(memo, key=lambda k: memo[k][2])
            if min(lb - math.log(blo), math.log(bhi) - lb) < 2 * BETA_XATOL:
                warns.append(f"n_max {n}: beta stopped at the bound {math.exp(lb):.4g}\" of [{blo:.4g}, "
                             f"{bhi:.4g}]\" (widen --beta-range)")
        b, prior, v, hit = memo[lb]
        return ({"nmax": n, "beta": b, "coefficients": probe.size, "amplitude": prior.amplitude,
                 "decay": prior.decay, "neg2lnz": v, "searched": once is None, "prior": prior, "theta": theta,
                 "hit": hit},
                warns + [f"n_max {n}: {h}" for h in hit])

    pilot_rows = {}  # n_max -> the pilot's row of it (its beta and prior start the ladder's)
    if theta_range is not None and n_max is None:
        tlo, thi = (float(v) for v in theta_range)
        if not (0 < tlo < thi):
            raise InputError(f"the theta_E range must satisfy 0 < lo < hi arcsec, got [{tlo:g}, {thi:g}]")
        # (the pilot: its two rungs and its theta_E search, a few seconds before the ladder starts)
        pbar = tqdm(disable=not progress, desc="source model (pilot theta_E)", unit="build")
        ticks.append(pbar.update)
        try:
            first, _ = rung(ladder[0], theta_e)
            pilot, _ = rung(ladder[1], theta_e, first)
            pilot_rows.update({ladder[0]: first, ladder[1]: pilot})
            fixed = ShapeletBasis(pilot["beta"], pilot["nmax"], kind)
            static = normal_static(fixed, inst)
            start = [pilot["prior"]]

            def at_theta(t):
                A, P, dWd = (np.asarray(v) for v in normal_at_beta(fixed.beta, *args, float(t), point, **static))
                prior, v, _ = optimise_order_prior(A, P, float(dWd), fixed, decay_bounds=(dlo, dhi), start=start[0])
                start[0] = prior
                pbar.update()
                return v

            # (a narrow well elsewhere in the range is left to the best fit's basin search; the prior
            # is then chosen again at the fitted theta_E, refine_choice)
            theta_e = float(minimize_scalar(at_theta, bounds=(tlo, thi), method="bounded",
                                            options={"xatol": 1e-3 * (thi - tlo)}).x)
        finally:
            pbar.close()
            ticks.clear()

    cands, rung_warns, stopped = [], {}, "the n_max ladder ended"

    def search(*js):
        """Rungs ``cands[j]``, each evaluated once at its neighbour's beta, with their betas
        searched from those (that value among the search's; two rungs side by side,
        :func:`~nsmass.inference.parallel.side_by_side`): the rows replaced, returned."""
        rows = [cands[j] for j in js]
        workers = build_workers(max(_rung_bytes(data, inst, r["coefficients"]) for r in rows), budget)
        inner = workers if len(rows) == 1 else 1  # (two rungs side by side, or one's builds)
        done = side_by_side([partial(rung, r["nmax"], theta_e, r, workers=inner) for r in rows], workers)
        for j, row, (new, w) in zip(js, rows, done):
            cands[j], rung_warns[row["nmax"]] = new, w
        return [cands[j] for j in js]

    def lowest():
        return min(range(len(cands)), key=lambda j: cands[j]["neg2lnz"])

    bar = tqdm(disable=not progress, desc="source model (evidence)", unit="build")
    ticks.append(bar.update)
    try:
        for i, n in enumerate(ladder):
            K = ShapeletBasis(blo, n, kind).size
            why = admissible(n, len(cands))
            if why == "memory" and not cands:
                from ..memory import require_memory

                require_memory(_rung_bytes(data, inst, K), f"the evidence search ({K} shapelets on "
                               f"{data.grid.npix} pixels)", "lower --nmax or fit a smaller field", budget)
            if why is not None:
                stopped = (f"n_max {n} would fit {K} coefficients to {data.n_good} pixels (> 1/3)" if why == "pixels"
                           else f"n_max {n} would exceed the memory budget")
                break
            bj = lowest() if cands else None
            best = None if bj is None else cands[bj]

            # each rung once at its neighbour's beta (the pilot's of that n_max, else the last
            # rung's): an upper bound on its -2 ln Z, and beta is searched only where the gain
            # rule needs it or the rung is chosen
            bar.set_postfix_str(f"n_max {n}")
            guess = pilot_rows.get(n) or (cands[-1] if cands else None)
            # (the rungs above are built once at this beta as well, unless the pilot has their own:
            # one build of the highest admissible serves them, the ladder being nested)
            n_build = None
            if guess is not None and i + 1 < len(ladder) and ladder[i + 1] not in pilot_rows:
                up = [m for m in takewhile(lambda m: admissible(m, len(cands) + 1) is None, ladder[i + 1:])
                      if _nested(kind, n, m)]
                n_build = up[-1] if up else None
            row, rung_warns[n] = rung(n, theta_e, guess, once=None if guess is None else guess["beta"],
                                      n_build=n_build)
            cands.append(row)
            gain = None if best is None else best["neg2lnz"] - row["neg2lnz"]
            if gain is not None and gain < STOP_GAIN and not (row["searched"] and best["searched"]):
                # short of the rule at one beta: the gain again from the two rungs' searched betas
                js = [j for j in (bj, len(cands) - 1) if not cands[j]["searched"]]
                search(*js)
                best, row = cands[bj], cands[-1]
                gain = best["neg2lnz"] - row["neg2lnz"]
            if gain is not None and gain < STOP_GAIN:
                stopped = f"n_max {n} gained {gain:.1f} < {STOP_GAIN:g} in -2 ln Z"
                break
        # the chosen rung's beta searched, and the rung below's while it is built once only (its
        # value there is an upper bound: at high S/N the evidence can be so sharp in beta that a
        # rung built at its neighbour's beta looks thousands worse than it is), downwards while
        # that one turns out better
        while True:
            j = lowest()
            js = [k for k in (j, j - 1) if k >= 0 and not cands[k]["searched"]]
            if not js:
                break
            search(*js)
        best = cands[j]
    finally:
        bar.close()
        ticks.clear()
    warns = [w for n in ladder for w in rung_warns.get(n, ())]
    if n_max is not None:
        stopped = f"n_max {n_max} given"
    elif best is cands[-1] and stopped == "the n_max ladder ended" and len(cands) == len(NMAX_LADDER):
        warns.append(f"the evidence still grew at the ladder's top n_max {best['nmax']}: the source may hold more "
                     "structure than the largest basis tried")
    basis = ShapeletBasis(best["beta"], best["nmax"], kind)
    for c in cands:
        del c["prior"], c["theta"], c["hit"]
    return SourceChoice(basis, OrderPrior(best["amplitude"], best["decay"]), best["neg2lnz"], float(theta_e),
                        cands, warns, stopped)


def refine_choice(choice, data, lens_pix, theta_e, *, instrument=None, lens_light=None, beta_bounds=None,
                  decay_bounds=DECAY_BOUNDS, likelihood=None):
    """The evidence's prior again at the fitted ``theta_e`` with the basis held (the pilot's
    theta_E is a guess): ``(SourceChoice, moved)``, ``moved`` when the amplitude changed by
    more than :data:`REFIT_AMPLITUDE` (relative) or the decay by more than
    :data:`REFIT_DECAY` -- then the fit is made again with the new prior.  ``likelihood``: the
    :class:`~nsmass.inference.fit.LensLikelihood` of this basis on ``data`` that found
    ``theta_e``: on the dense path its normal equations there serve (no build; the fast
    path's are a series, and the evidence is the dense design's)."""
    if not np.isfinite(theta_e):
        return choice, False
    normal = None
    if likelihood is not None:
        if likelihood.data is not data or likelihood.basis != choice.basis or likelihood.lens_light != lens_light:
            raise InputError("the likelihood given to refine_choice must be of this data, with the choice's basis "
                             "and lens light")
        if likelihood.method == "direct":
            normal = likelihood.normal_at(theta_e)
    new = choose_source(data, lens_pix, theta_e, instrument=instrument, lens_light=lens_light,
                        n_max=choice.basis.n_max, beta=choice.basis.beta, beta_bounds=beta_bounds,
                        decay_bounds=decay_bounds, kind=choice.basis.kind, normal=normal)
    new.candidates, new.stopped = choice.candidates, choice.stopped
    new.warnings = choice.warnings + [w for w in new.warnings if w not in choice.warnings]
    moved = (abs(math.log(new.prior.amplitude / choice.prior.amplitude)) > REFIT_AMPLITUDE
             or abs(new.prior.decay - choice.prior.decay) > REFIT_DECAY)
    return new, moved
