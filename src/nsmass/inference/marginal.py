r"""Analytic marginalisation of the linear shapelet coefficients.

Derivation (replaces the garbled sign of Tian & Mao 2012 eq. 6)
----------------------------------------------------------------
Data ``d`` (N pixels), model ``L a`` (L: N x K lensed basis, a: K coefficients),
Gaussian noise with weights ``W = diag(1/sigma^2)`` (0 for masked pixels), and a
Gaussian prior ``a ~ N(0, Lambda^-1)`` (``Lambda = 0``: the paper's flat prior).
Completing the square in ``a``::

    (d - La)^T W (d - La) + a^T Lambda a
        = d^T W d - P^T C P + (a - CP)^T C^-1 (a - CP),
    C^-1 = L^T W L + Lambda,     P = L^T W d,      a_hat = C P,

so integrating ``exp(-chi^2/2) N(a; 0, Lambda^-1)`` over ``a`` gives::

    -2 ln L(theta_E; z) = d^T W d - P^T C P + ln det C^-1 - ln det Lambda
                          + [N ln 2pi + sum ln sigma^2]                   (data only)

With the flat prior the ``- ln det Lambda`` term is replaced by ``- K ln 2pi`` plus the
(infinite, but theta-independent) log prior volume, and is dropped.  The paper prints
``2 ln L = ln det C + P^T C P - d^T W d``: that is exactly ``-1 x`` the first three terms
above (``ln det C = -ln det C^-1``), i.e. the quantity to *minimise* is
``d^T W d - P^T C P + ln det C^-1``, as in Coles et al. eq. 8.

``neg2lnl`` returned here is ``d^T W d - P^T C P + ln det C^-1 [- ln det Lambda]``;
``constant`` holds the bracketed data-only term for callers that need a normalised
density (e.g. a sky level that changes W).  The residual chi-square of the best-fit
coefficients is reported separately:
``chi2 = (d - L a_hat)^T W (d - L a_hat) = d^T W d - P^T C P - a_hat^T Lambda a_hat``.

Numerics: ``C^-1`` is Jacobi-scaled (``D^-1/2 C^-1 D^-1/2``) before its Cholesky
factorisation, so the log-determinant and the condition estimate do not depend on the
(arbitrary) units of the basis; an ill-conditioned or non-positive-definite matrix is
flagged, and :func:`check_conditioning` turns the flag into an
:class:`~nsmass.errors.IllConditionedError` that names the knob to turn.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import IllConditionedError

__all__ = [
    "MarginalResult",
    "solve_normal",
    "marginal_neg2lnl",
    "marginal_likelihood",
    "normal_equations",
    "gaussian_amplitudes",
    "check_conditioning",
    "data_constant",
    "RCOND_MIN",
]

# Reciprocal condition number (of the Jacobi-scaled normal matrix) below which the
# Cholesky solution loses more than ~4 of float64's 16 digits in the coefficients.
RCOND_MIN = 1e-12


class MarginalResult(NamedTuple):
    neg2lnl: jax.Array  # d'Wd - P'CP + ln det C^-1 [- ln det Lambda]
    chi2: jax.Array  # residual chi^2 at the best-fit coefficients
    logdet: jax.Array  # ln det C^-1 (- ln det Lambda with a prior)
    coef: jax.Array  # best-fit (posterior mean) coefficients a_hat
    rcond: jax.Array  # estimated reciprocal condition number (NaN if not PD)


def solve_normal(A, P, dWd, prior_precision=None):
    """Marginal likelihood from the normal equations ``A = L^T W L``, ``P = L^T W d``.

    ``prior_precision``: None (flat prior) or the diagonal of ``Lambda`` (shape (K,));
    zero entries are flat priors on those amplitudes.
    """
    if prior_precision is not None:
        lam = jnp.broadcast_to(jnp.asarray(prior_precision, A.dtype), P.shape)
        A = A + jnp.diag(lam)
        # a zero precision is a flat prior on that amplitude (e.g. the lens's own light)
        prior_logdet = jnp.sum(jnp.log(jnp.where(lam > 0, lam, 1.0)))
    else:
        prior_logdet = 0.0
    diag = jnp.diagonal(A)
    ok_diag = diag > 0
    sdiag = jnp.where(ok_diag, diag, 1.0)
    s = 1.0 / jnp.sqrt(sdiag)
    As = A * s[:, None] * s[None, :]
    chol = jnp.linalg.cholesky(As)
    cd = jnp.diagonal(chol)
    rcond = (jnp.min(cd) / jnp.max(cd)) ** 2
    rcond = jnp.where(jnp.all(ok_diag) & jnp.all(jnp.isfinite(cd)), rcond, jnp.nan)
    Ps = P * s
    u = jax.scipy.linalg.solve_triangular(chol, Ps, lower=True)
    pcp = jnp.dot(u, u)
    coef = s * jax.scipy.linalg.solve_triangular(chol.T, u, lower=False)
    logdet = 2.0 * jnp.sum(jnp.log(cd)) + jnp.sum(jnp.log(sdiag)) - prior_logdet
    if prior_precision is not None:
        chi2 = dWd - pcp - jnp.dot(coef * lam, coef)
    else:
        chi2 = dWd - pcp
    return MarginalResult(dWd - pcp + logdet, chi2, logdet, coef, rcond)


@jax.custom_jvp
def marginal_neg2lnl(A, P, dWd, prior_precision=None):
    """``(neg2lnl, rcond)`` of :func:`solve_normal`, with a derivative rule that samplers
    can afford: ``d(-2 ln L) = d(d^T W d) - 2 a^T dP + a^T dA a + tr(C dA)`` (``a = C P``,
    ``C = (A + Lambda)^-1``), so each tangent costs two K x K contractions on top of one
    inverse shared by all tangents -- not the triangular solves of a differentiated
    Cholesky per tangent (the collapsed models' forward-mode gradients)."""
    r = solve_normal(A, P, dWd, prior_precision)
    return r.neg2lnl, r.rcond


@marginal_neg2lnl.defjvp
def _marginal_neg2lnl_jvp(primals, tangents):
    A, P, dWd, prior = primals
    dA, dP, ddWd = tangents[:3]
    if prior is not None:
        lam = jnp.broadcast_to(jnp.asarray(prior, A.dtype), P.shape)
        At = A + jnp.diag(lam)
        prior_logdet = jnp.sum(jnp.log(jnp.where(lam > 0, lam, 1.0)))
    else:
        At, prior_logdet = A, 0.0
    # one Jacobi-scaled Cholesky serves the value, the condition estimate and the inverse
    diag = jnp.diagonal(At)
    ok_diag = diag > 0
    sdiag = jnp.where(ok_diag, diag, 1.0)
    sc = 1.0 / jnp.sqrt(sdiag)
    c = jnp.linalg.cholesky(At * sc[:, None] * sc[None, :])
    cd = jnp.diagonal(c)
    rcond = jnp.where(jnp.all(ok_diag) & jnp.all(jnp.isfinite(cd)), (jnp.min(cd) / jnp.max(cd)) ** 2, jnp.nan)
    Cs = jax.scipy.linalg.cho_solve((c, True), jnp.eye(P.shape[0], dtype=A.dtype))
    C = sc[:, None] * Cs * sc[None, :]
    a = C @ P
    neg2lnl = dWd - jnp.dot(P, a) + 2.0 * jnp.sum(jnp.log(cd)) + jnp.sum(jnp.log(sdiag)) - prior_logdet
    d = ddWd - 2.0 * jnp.dot(a, dP) + jnp.dot(a, dA @ a) + jnp.sum(C * dA)
    return (neg2lnl, rcond), (d, jnp.zeros_like(rcond))


def gaussian_amplitudes(A, P, prior_precision, key):
    """Mean ``C P`` and one draw of the amplitudes' Gaussian posterior, covariance
    ``C = (A + Lambda)^-1`` (``A = L^T W L``, ``P = L^T W d``; Jacobi-scaled Cholesky)."""
    if prior_precision is not None:
        A = A + jnp.diag(jnp.broadcast_to(jnp.asarray(prior_precision, A.dtype), (A.shape[0],)))
    s = 1.0 / jnp.sqrt(jnp.diagonal(A))
    c = jnp.linalg.cholesky(A * s[:, None] * s[None, :])
    mean = s * jax.scipy.linalg.cho_solve((c, True), P * s)
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    return mean, mean + s * jax.scipy.linalg.solve_triangular(c.T, eps, lower=False)


def normal_equations(L, d, w):
    """``(A, P) = (L^T W L, L^T W d)`` for a design ``L`` (N, K), data ``d`` (N,) and
    weights ``w = 1/sigma^2`` (N,; 0 = masked)."""
    Lw = L * w[:, None]
    return L.T @ Lw, Lw.T @ d


def marginal_likelihood(L, d, w, prior_precision=None):
    """Marginal likelihood for a design matrix ``L`` (N, K), data ``d`` (N,) and
    weights ``w = 1/sigma^2`` (N,; 0 = masked)."""
    A, P = normal_equations(L, d, w)
    return solve_normal(A, P, jnp.sum(w * d * d), prior_precision)


def data_constant(variance, mask=None):
    """``N ln 2pi + sum ln sigma^2`` over unmasked pixels (the theta-independent part)."""
    v = np.asarray(variance, dtype=float).ravel()
    good = np.ones_like(v, bool) if mask is None else ~np.asarray(mask, bool).ravel()
    return float(good.sum() * np.log(2 * np.pi) + np.log(v[good]).sum())


def check_conditioning(rcond, *, beta=None, n_max=None, pixscale=None, field=None, what="normal matrix"):
    """Raise :class:`IllConditionedError` if ``rcond`` (array or scalar) flags a
    non-positive-definite or ill-conditioned normal matrix.  The geometry arguments, if
    given, go into the message so the user knows which knob to turn."""
    r = np.asarray(rcond, dtype=float)
    bad = ~np.isfinite(r) | (r < RCOND_MIN)
    if not np.any(bad):
        return
    worst = np.nanmin(r) if np.any(np.isfinite(r)) else float("nan")
    msg = [
        f"the {what} L^T W L is "
        + ("not positive definite" if not np.isfinite(worst) else f"ill-conditioned (reciprocal condition ~{worst:.1e} < {RCOND_MIN:g})")
        + ": some shapelet coefficients are not constrained by the data."
    ]
    if beta is not None and n_max is not None:
        tmin = beta / np.sqrt(n_max + 1)
        tmax = beta * np.sqrt(n_max + 1)
        geo = f" The basis resolves {tmin:.4g}\" to {tmax:.4g}\" (beta={beta:g}\", n_max={n_max})"
        if pixscale is not None and field is not None:
            geo += f"; the data cover {pixscale:g}\" pixels over a {field:g}\" field"
        msg.append(geo + ".")
        if pixscale is not None and tmin < 0.5 * pixscale:
            msg.append(" Its smallest scale is below the pixel: increase beta or lower n_max.")
        if field is not None and tmax > field:
            msg.append(" Its largest scale exceeds the field: decrease beta, lower n_max, or fit a larger field.")
    msg.append(" Knobs: beta (--beta), n_max (--nmax), the field size, or a coefficient prior.")
    raise IllConditionedError("".join(msg))
