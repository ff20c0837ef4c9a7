r"""Shapelets plus a local GP patch: a source with freedom where theta_E is measured.

The evidence's shapelet source (:mod:`~nsmass.inference.source`) describes the galaxy as a
whole, and a shapelet set centred on it resolves fine scales only near its centre; compact
structure beside the lens is then turned into "lensing".  Widening the whole prior frees the
lensing too (``benchmarks/studies/wide_prior.py``).  This model keeps the evidence's shapelets
and prior and adds a :class:`~nsmass.model.source_grid.NodeGrid` patch of cubic B-splines
about the lens with a Matérn-3/2 GP prior ``w ~ N(0, sigma^2 R(ell))``.  In whitened weights
``w = chol(R) u``, ``u ~ N(0, sigma^2 I)``, the prior is diagonal again and the evidence is
the same formula (:func:`~nsmass.inference.source.order_prior_neg2lnz`); with the shapelets
eliminated once (:class:`PatchSystem`) it costs one eigen-decomposition per ``ell`` and
O(K_patch) per ``sigma``.  ``sigma`` and ``ell`` maximise it; ``sigma -> 0`` is the shapelet
model alone, so the gain in ``-2 ln Z`` says whether the data want the patch.

theta_E's posterior is the evidence on a grid with ``sigma`` profiled (or integrated) at
every theta_E (``ell`` held at the pilot's), a flat prior on theta_E; its 16/84 and
2.5/97.5 % points are the intervals.  Measured on the study's held-out galaxies
(``benchmarks/studies/local_patch.py``): the evidence rarely wants the patch on the AEGIS
stamps, more often on GalSim's clumpy RandomKnots, where it shrinks the pulls.
"""

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import cho_factor, cho_solve, cholesky
from scipy.optimize import minimize_scalar
from scipy.special import logsumexp

from ..errors import InputError
from ..model.source_grid import NodeGrid
from .evidence_curve import evidence_posterior
from .source import _source_setup, normal_at_beta, normal_static, order_prior_neg2lnz

__all__ = ["PatchFit", "PatchSystem", "fit_with_patch", "patch_neg2lnz", "optimise_patch", "PATCH_RADIUS_PIX",
           "ELL_BOUNDS_H", "SIGMA_BOUNDS"]

PATCH_RADIUS_PIX = 8.0  # the patch's half-width in pixels about the lens (holds the theta_E information)
ELL_BOUNDS_H = (0.5, 30.0)  # the Matérn length, in node spacings
SIGMA_BOUNDS = (1e-5, 1.0)  # the patch amplitude, times the image's peak pixel
SIGMA_MARGINAL_POINTS = 101  # ln sigma grid of amplitude="marginal"
JITTER = 1e-8


@dataclass
class PatchSystem:
    """The evidence's dependence on the patch, at fixed normal equations: the shapelets (and
    flat amplitudes) eliminated once, so that ``-2 ln Z`` in ``(sigma, ell)`` costs one
    eigen-decomposition per ``ell`` and O(K_patch) per ``sigma``::

        -2 ln Z = c0 - sum_i sigma^2 q_i^2 / (1 + sigma^2 e_i) + sum_i ln(1 + sigma^2 e_i)

    ``e``, ``q``: the eigenvalues of the whitened Schur complement ``C' S C`` of the patch
    block and the projections of its right-hand side, ``C = chol R(ell)``; ``c0`` the
    shapelets-alone ``-2 ln Z`` (the limit ``sigma -> 0``)."""

    S: np.ndarray  # the patch block's Schur complement (K_p, K_p)
    r: np.ndarray  # its right-hand side (K_p,)
    c0: float

    @classmethod
    def build(cls, A, P, dWd, lam_s, ks, kp):
        """From normal equations ordered (shapelets ``ks``, patch ``kp``, flat amplitudes)
        and the shapelets' prior precisions ``lam_s``."""
        A, P = np.asarray(A, float), np.asarray(P, float)
        p = np.arange(ks, ks + kp)
        o = np.setdiff1d(np.arange(len(P)), p)
        lam_o = np.concatenate([lam_s, np.zeros(len(o) - ks)])
        c0, _ = order_prior_neg2lnz(A[np.ix_(o, o)], P[o], dWd, lam_o)
        M = A[np.ix_(o, o)] + np.diag(lam_o)
        sc = 1.0 / np.sqrt(np.diag(M))
        f = cho_factor(M * sc[:, None] * sc[None, :], lower=True)
        X = sc[:, None] * cho_solve(f, sc[:, None] * np.column_stack([A[np.ix_(o, p)], P[o]]))
        S = A[np.ix_(p, p)] - A[np.ix_(p, o)] @ X[:, :kp]
        r = P[p] - A[np.ix_(p, o)] @ X[:, kp]
        return cls(0.5 * (S + S.T), r, float(c0))

    def spectrum(self, chol):
        e, U = np.linalg.eigh(chol.T @ self.S @ chol)
        return np.clip(e, 0.0, None), U.T @ (chol.T @ self.r)

    def neg2lnz(self, sigma, e, q):
        s2e = sigma * sigma * e
        return float(self.c0 - np.sum(sigma * sigma * q * q / (1.0 + s2e)) + np.sum(np.log1p(s2e)))


def patch_neg2lnz(A, P, dWd, lam_s, ks, chol, sigma):
    """``-2 ln Z`` of shapelets (prior precisions ``lam_s``, the first ``ks`` amplitudes) plus
    the patch (next ``chol.shape[0]`` amplitudes, prior ``sigma^2 chol chol'``) and flat
    amplitudes after them, for normal equations ``A, P, d'Wd`` (+ the data constant)."""
    sys_ = PatchSystem.build(A, P, dWd, lam_s, ks, chol.shape[0])
    return sys_.neg2lnz(sigma, *sys_.spectrum(chol))


def _best_sigma(system, e, q, bounds):
    lo, hi = (math.log(v) for v in bounds)
    r = minimize_scalar(lambda ls: system.neg2lnz(math.exp(ls), e, q), bounds=(lo, hi), method="bounded",
                        options={"xatol": 0.005})
    return math.exp(float(r.x)), float(r.fun)


def _chol(patch, ell):
    return cholesky(patch.correlation(ell) + JITTER * np.eye(patch.size), lower=True)


def optimise_patch(system, patch, sigma_bounds, ell_bounds):
    """Maximise the evidence of a :class:`PatchSystem` over the patch's ``(sigma, ell)``.
    Returns ``(sigma, ell, -2 ln Z, bounds_hit)``."""
    memo = {}

    def at_ell(le):
        ell = math.exp(le)
        s, v = _best_sigma(system, *system.spectrum(_chol(patch, ell)), sigma_bounds)
        memo[le] = (s, ell, v)
        return v

    lo, hi = (math.log(v) for v in ell_bounds)
    minimize_scalar(at_ell, bounds=(lo, hi), method="bounded", options={"xatol": 0.02})
    le = min(memo, key=lambda k: memo[k][2])
    s, ell, v = memo[le]
    hit = []
    if min(le - lo, hi - le) < 0.05:
        hit.append(f"patch length at the bound {ell:.3g}\" of [{ell_bounds[0]:.3g}, {ell_bounds[1]:.3g}]\"")
    ls = math.log(s)
    if min(ls - math.log(sigma_bounds[0]), math.log(sigma_bounds[1]) - ls) < 0.05:
        hit.append(f"patch amplitude at the bound {s:.3g} of [{sigma_bounds[0]:.3g}, {sigma_bounds[1]:.3g}]")
    return s, ell, v, hit


@dataclass
class PatchFit:
    """theta_E from shapelets + a local GP patch (its posterior on a grid)."""

    theta_e: float  # the posterior's mode [arcsec]
    err_minus: float  # mode - 16 % point
    err_plus: float  # 84 % point - mode
    interval68: tuple
    interval95: tuple
    sigma: float  # the patch amplitude at the mode [counts per pixel]
    ell: float  # the Matérn length [arcsec]
    neg2lnz: float  # at the mode, with the patch
    neg2lnz_shapelets: float  # at the mode, the shapelets alone (sigma -> 0)
    reduced_chi2: float
    patch: NodeGrid
    grid: np.ndarray = field(repr=False)
    neg2lnz_grid: np.ndarray = field(repr=False)
    warnings: list = field(default_factory=list)

    @property
    def evidence_gain(self):
        """``-2 ln Z`` of the shapelets alone minus with the patch (> 0: the data want it)."""
        return self.neg2lnz_shapelets - self.neg2lnz

    def to_dict(self):
        return {"source": "shapelets+patch", "theta_e": self.theta_e, "err_minus": self.err_minus,
                "err_plus": self.err_plus, "interval68": list(self.interval68), "interval95": list(self.interval95),
                "patch": {**self.patch.to_dict(), "sigma": self.sigma, "ell": self.ell},
                "neg2lnz": self.neg2lnz, "evidence_gain": self.evidence_gain, "reduced_chi2": self.reduced_chi2,
                "grid": [float(v) for v in self.grid], "neg2lnz_grid": [float(v) for v in self.neg2lnz_grid],
                "warnings": self.warnings}


def fit_with_patch(data, lens_pix, basis, prior, theta_pilot, theta_range, *, instrument=None, lens_light=None,
                   radius_pix=PATCH_RADIUS_PIX, spacing=None, n_grid=9, refine=15, amplitude="profile"):
    """theta_E with the evidence's shapelet source (``basis``, ``prior``: an
    :class:`~nsmass.model.source_prior.OrderPrior`, as :func:`~nsmass.inference.source.choose_source`
    returns) plus a local GP patch about the lens (spacing default one pixel).  The patch's
    hyperparameters maximise the evidence at ``theta_pilot``; theta_E's posterior is then the
    evidence, ``sigma`` profiled: ``n_grid`` points over ``theta_range``, Brent for the mode
    in the best bracket (and about ``theta_pilot``, where a narrow peak can hide between them),
    ``refine`` points over +-5 widths (a parabola's) about it.  ``amplitude="marginal"``: sigma
    integrated over its range under a log-uniform prior instead of profiled (``ell`` stays the
    pilot's).  Returns a :class:`PatchFit`."""
    lo, hi = (float(v) for v in theta_range)
    if not (0 < lo < hi):
        raise InputError(f"the theta_E range must satisfy 0 < lo < hi arcsec, got [{lo:g}, {hi:g}]")
    g = data.grid
    inst, args, point = _source_setup(data, lens_pix, instrument, lens_light)
    zx, zy = args[4], args[5]
    h = g.pixscale if spacing is None else float(spacing)
    patch = NodeGrid.around(zx, zy, radius_pix * g.pixscale, h)
    static = normal_static(basis, inst, patch=patch)
    lam_s = 1.0 / prior.sigma(basis) ** 2
    n_flat = 0 if point is None else 1
    peak = float(np.max(np.abs(data.clean_image)))
    sb = (SIGMA_BOUNDS[0] * peak, SIGMA_BOUNDS[1] * peak)
    eb = (ELL_BOUNDS_H[0] * h, ELL_BOUNDS_H[1] * h)

    def normal(t):
        return [np.asarray(v, float) for v in normal_at_beta(basis.beta, *args, float(t), point, **static)]

    ks, kp = basis.size, patch.size
    A, P, dWd = normal(theta_pilot)
    sigma, ell, _, warns = optimise_patch(PatchSystem.build(A, P, float(dWd), lam_s, ks, kp), patch, sb, eb)
    chol = _chol(patch, ell)

    if amplitude not in ("profile", "marginal"):
        raise InputError(f"amplitude must be 'profile' or 'marginal', got {amplitude!r}")
    log_sigmas = np.linspace(math.log(sb[0]), math.log(sb[1]), SIGMA_MARGINAL_POINTS)

    def at(t):
        A, P, dWd = normal(t)
        system = PatchSystem.build(A, P, float(dWd), lam_s, ks, kp)
        e, q = system.spectrum(chol)
        if amplitude == "profile":
            s, v = _best_sigma(system, e, q, sb)
        else:  # a log-uniform prior on sigma over its range, integrated on a grid
            vs = np.array([system.neg2lnz(math.exp(ls), e, q) for ls in log_sigmas])
            s = math.exp(float(log_sigmas[np.argmin(vs)]))
            v = float(-2.0 * (logsumexp(-0.5 * vs) - math.log(len(vs))))
        return v, s, (A, P, float(dWd), system.c0)

    memo = {}

    def value(t):
        if t not in memo:
            memo[t] = at(t)
        return memo[t][0]

    curve = evidence_posterior(value, lo, hi, theta_pilot, n_grid=n_grid, refine=refine)
    if curve.at_end:
        warns.append(f"theta_E's posterior peaks at the end of the range [{lo:g}, {hi:g}]\"")
    t, ts, vs = curve.theta_e, curve.grid, curve.neg2lnz
    (q16, q84), (q025, q975) = curve.interval68, curve.interval95
    v_patch, s, (A, P, dWd, v_shap) = memo[t]
    # the residual chi^2 at the posterior mean amplitudes, over the good pixels
    T = np.eye(len(P))
    T[ks:ks + kp, ks:ks + kp] = chol
    Aw, Pw = T.T @ A @ T, T.T @ P
    lam = np.concatenate([lam_s, np.full(kp, 1.0 / s**2), np.zeros(n_flat)])
    M = Aw + np.diag(lam)
    amp = np.linalg.solve(M, Pw)
    chi2 = dWd - 2 * amp @ Pw + amp @ Aw @ amp
    gamma = float(len(lam) - np.sum(lam * np.diag(np.linalg.inv(M))))
    rchi2 = chi2 / max(data.n_good - gamma - 1, 1.0)
    return PatchFit(t, t - q16, q84 - t, (q16, q84), (q025, q975), s, ell, float(v_patch), float(v_shap),
                    float(rchi2), patch, ts, vs, warns)
