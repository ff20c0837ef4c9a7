"""Several exposures of one galaxy: one theta_E, shared shapelet coefficients.

The galaxy is fixed on the sky; the lens (a pulsar moving by tens of mas a year) sits at
a different place in each frame, or off the frame altogether, where the frame is simply
an unlensed image of the same source.  Each frame keeps its own grid, PSF, pixel
response, variance, mask and lens position; its basis is the shared one centred on the
galaxy's position in that frame.  The frames' noise is independent, so the Gaussian
likelihood of the shared coefficients is the product of the frames' and its normal
equations add::

    A = sum_k A_k(theta_E, z_k),   P = sum_k P_k,   d^T W d = sum_k d_k^T W_k d_k,

(with the lens's own light, one flux per frame: its rows and columns are kept apart,
the shapelet block is summed).  The marginal of the coefficients is then exact, as for
one frame (:mod:`~nsmass.inference.marginal`), with the coefficient prior applied once.
Every frame may use either path (fast series or dense design), since only its normal
equations enter.
"""

from dataclasses import replace
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from .fit import LensLikelihood, ThetaFit, amplitude_with_theta_error, effective_parameters, prior_precision, solve_dense
from .marginal import check_conditioning, solve_normal

__all__ = ["JointLikelihood", "joint_normal", "register_frames", "search_offsets"]


def joint_normal(parts, K, flags):
    """Sum per-frame normal equations ``[(A_k, P_k, dWd_k)]`` into the joint ones.

    ``K``: shared coefficients; ``flags[k]``: frame ``k`` has a lens-flux amplitude (its
    last row/column), which gets its own slot after the ``K`` shared ones (in frame order).
    Traceable; returns ``(A, P, dWd)`` of size ``K + sum(flags)``."""
    n = K + sum(flags)
    A = jnp.zeros((n, n))
    P = jnp.zeros(n)
    dWd = 0.0
    j = K
    for (Ak, Pk, dk), ll in zip(parts, flags):
        A = A.at[:K, :K].add(Ak[:K, :K])
        P = P.at[:K].add(Pk[:K])
        if ll:
            A = A.at[:K, j].add(Ak[:K, K]).at[j, :K].add(Ak[K, :K]).at[j, j].add(Ak[K, K])
            P = P.at[j].add(Pk[K])
            j += 1
        dWd = dWd + dk
    return A, P, dWd


@lru_cache(maxsize=32)
def _joint_core(normals, K, flags):
    """``(theta_E, frame_args, prior) -> MarginalResult`` of the frames together (one program
    per combination of frame builds)."""

    def core(t, frame_args, prior):
        parts = [f(t, *args) for f, args in zip(normals, frame_args)]
        A, P, dWd = joint_normal(parts, K, flags)
        return solve_normal(A, P, dWd, prior)

    return jax.jit(core)


class JointLikelihood(ThetaFit):
    """-2 ln L(theta_E) of several :class:`~nsmass.inference.fit.LensLikelihood` frames of
    the same galaxy, its shapelet coefficients shared and marginalised together.

    The frames' bases must agree in scale, order and kind (their centres may differ: the
    galaxy's position in each frame) and carry the same coefficient prior, applied once.
    :meth:`from_exposures` builds the frames from exposures, lens positions and the
    galaxy's offset in each frame."""

    def __init__(self, frames):
        frames = tuple(frames)
        if not frames:
            raise InputError("a joint fit needs at least one frame")
        if not all(isinstance(f, LensLikelihood) for f in frames):
            raise InputError("the frames of a joint fit must be nsmass.inference.fit.LensLikelihood objects")
        b0 = frames[0].basis
        for i, f in enumerate(frames[1:], 2):
            b = f.basis
            if (b.beta, b.n_max, b.kind) != (b0.beta, b0.n_max, b0.kind):
                raise InputError(f"frame {i} uses a different shapelet basis (beta={b.beta:g}\", n_max={b.n_max}, "
                                 f"{b.kind}) from frame 1's (beta={b0.beta:g}\", n_max={b0.n_max}, {b0.kind}): "
                                 "the frames share one set of coefficients")
            if not _same_prior(f.prior_sigma, frames[0].prior_sigma, b0.size):
                raise InputError(f"frame {i} has a different coefficient prior from frame 1's: it is applied once")
        if not any(not f.outside for f in frames):
            raise InputError("the lens is outside every frame: there is no lensed image to fit")
        self.frames = frames
        self.basis = b0
        self.K = b0.size
        self.flags = tuple(f.lens_light is not None for f in frames)
        self.n_linear = self.K + sum(self.flags)
        self.n_good = sum(f.data.n_good for f in frames)
        self.dof = self.n_good - (self.n_linear + 1)
        if self.dof <= 0:
            raise InputError(f"{self.n_good} unmasked pixels cannot constrain {self.n_linear} amplitudes + theta_E")
        prior = prior_precision(frames[0].prior_sigma, b0)
        if prior is not None and sum(self.flags):  # flat priors on the lens's fluxes
            prior = jnp.concatenate([prior, jnp.zeros(sum(self.flags))])
        self.prior = prior
        self._assemble()

    @classmethod
    def from_exposures(cls, exposures, basis, lens_pix, *, source_offsets=None, lens_light=None, **kw):
        """Frames from ``exposures``, one lens position per frame (``lens_pix``: pixels from
        each frame's central pixel) and the galaxy's offset in each frame
        (``source_offsets``: arcsec from the central pixel, default 0: registered frames).
        A lens off a frame is allowed (that frame is an unlensed image; it carries no
        lens-light amplitude); ``kw`` go to every :class:`LensLikelihood`."""
        exposures = list(exposures)
        lens_pix = [tuple(p) for p in lens_pix]
        if len(lens_pix) != len(exposures):
            raise InputError(f"{len(exposures)} frames need {len(exposures)} lens positions, got {len(lens_pix)}")
        offs = [(0.0, 0.0)] * len(exposures) if source_offsets is None else [tuple(o) for o in source_offsets]
        if len(offs) != len(exposures):
            raise InputError(f"{len(exposures)} frames need {len(exposures)} source offsets, got {len(offs)}")
        frames = []
        for ex, z, (ox, oy) in zip(exposures, lens_pix, offs):
            inside = ex.grid.contains(*z)
            b = replace(basis, cx=basis.cx + float(ox), cy=basis.cy + float(oy))
            frames.append(LensLikelihood(ex, b, z, outside=not inside, lens_light=lens_light if inside else None,
                                         **kw))
        return cls(frames)

    # ------------------------------------------------------------------ build
    def _assemble(self):
        self._core = _joint_core(tuple(f._normal for f in self.frames), self.K, self.flags)
        self._args = (tuple(f._args for f in self.frames), self.prior)
        core, args = self._core, self._args
        self._fn = lambda t: core(t, *args)
        self._f = lambda t: core(t, *args).neg2lnl

    @property
    def theta_e_max(self):
        return min(f.theta_e_max for f in self.frames)

    def _ensure_range(self, theta_max, grow=1.0):
        before = [f._args for f in self.frames]
        for f in self.frames:
            f._ensure_range(theta_max, grow)
        if any(f._args is not b for f, b in zip(self.frames, before)):
            self._assemble()

    def _check(self, rcond):
        g = self.frames[0].grid
        check_conditioning(rcond, beta=self.basis.beta, n_max=self.basis.n_max, pixscale=g.pixscale,
                           field=max(max(f.grid.field) for f in self.frames), what="joint normal matrix")

    def _dof_at(self, theta_e):
        """``N_good - gamma - 1`` with a prior (:func:`~nsmass.inference.fit.effective_parameters`)."""
        if self.prior is None:
            return self.dof
        return float(self.n_good - effective_parameters(self._normal_dense(float(theta_e))[0], self.prior) - 1)

    # ------------------------------------------------------------------ amplitudes
    def _normal_dense(self, t):
        """Joint ``(A, P)`` (numpy, no prior) from each frame's dense design at ``theta_E = t``,
        and the designs."""
        designs = [f._dense_design(t) for f in self.frames]
        parts = [f._dense_normal(L) + (0.0,) for f, L in zip(self.frames, designs)]
        A, P, _ = joint_normal(parts, self.K, self.flags)
        return np.asarray(A), np.asarray(P), designs

    def _frame_amplitudes(self, a, k):
        """Frame ``k``'s amplitudes (shared coefficients [+ its lens flux]) from the joint ``a``."""
        if not self.flags[k]:
            return a[: self.K]
        j = self.K + sum(self.flags[:k])
        return np.concatenate([a[: self.K], a[j:j + 1]])

    def amplitudes(self, theta_e):
        """Joint best-fit amplitudes at ``theta_E`` and their covariance: the ``K`` shared
        coefficients, then one lens flux [photons] per frame with lens light, in frame order."""
        t = float(self._check_theta(theta_e)[0])
        A, P, _ = self._normal_dense(t)
        return solve_dense(A, P, self.prior)

    def lens_flux(self, theta_e, frame, sigma_theta=None):
        """``(flux, error)`` of the lens's light [photons] in ``frame`` (0-based) at ``theta_E``;
        the error as :meth:`LensLikelihood.lens_flux` (theta_E's error carried in if given)."""
        if not self.flags[frame]:
            raise InputError(f"frame {frame + 1} has no lens light amplitude")
        return amplitude_with_theta_error(self.amplitudes, self.K + sum(self.flags[:frame]), theta_e, sigma_theta)

    def noise_free_refit(self, theta_e, lo, hi):
        """Best fit of the noise-free frames of the joint best model at ``theta_E`` (see
        :meth:`LensLikelihood.noise_free_refit`): the estimator's own bias here."""
        t = float(self._check_theta(theta_e)[0])
        A, P, designs = self._normal_dense(t)
        a = solve_dense(A, P, self.prior)[0]
        twins = [f._twin((L @ self._frame_amplitudes(a, k)).reshape(f.grid.shape), max(f.theta_e_max, hi))
                 for k, (f, L) in enumerate(zip(self.frames, designs))]
        return JointLikelihood(twins).best_fit(lo, hi)


def _same_prior(a, b, K):
    if a is None or b is None:
        return a is None and b is None
    return bool(np.array_equal(np.broadcast_to(np.asarray(a, float), (K,)), np.broadcast_to(np.asarray(b, float), (K,))))


# ---------------------------------------------------------------------- registration
def registration_objective(jl, sigma_pix, moves_lens=False):
    """Jitted ``Phi(theta_E, r) = -2 ln L + sum_k |r_k|^2 / sigma_k^2`` of the joint fit
    ``jl`` with frames 2..F moved by ``r`` (F-1, 2) [pixels] from their registration: each
    such frame's galaxy (and its lens, when ``moves_lens``) shifted by ``r_k``.  Dense
    designs (:func:`~nsmass.model.design.telescope_design`, traceable in the shift) with
    each frame's PSF, pixel response, lens light, weights and mask; the coefficients
    marginalised as in the joint fit.  Differentiable in both arguments."""
    from ..model.design import telescope_design

    F = len(jl.frames)
    sig = jnp.asarray(np.broadcast_to(np.asarray(sigma_pix, float), (F - 1,)))
    data = [(f.grid, f.basis, f.zx, f.zy, f.instrument, f.lens_light, f._d.ravel(), f._w.ravel())
            for f in jl.frames]

    def phi(t, r):
        parts = []
        for k, (grid, basis, zx, zy, inst, light, d, w) in enumerate(data):
            shift = (0.0, 0.0) if k == 0 else (r[k - 1, 0] * grid.pixscale, r[k - 1, 1] * grid.pixscale)
            lx, ly = (zx + shift[0], zy + shift[1]) if moves_lens else (zx, zy)
            L = telescope_design(grid, basis, lx, ly, t, inst, light, source_shift=shift)
            Lw = L * w[:, None]
            parts.append((Lw.T @ L, Lw.T @ d, jnp.sum(w * d * d)))
        A, P, dWd = joint_normal(parts, jl.K, jl.flags)
        return solve_normal(A, P, dWd, jl.prior).neg2lnl + jnp.sum(r ** 2 / sig[:, None] ** 2)

    return jax.jit(phi)


def search_offsets(score, sig):
    """Registration offsets (F-1, 2) [pixels] minimising ``score`` -- a function of candidate
    offsets (n, F-1, 2) returning n values (NaN/inf: not allowed): frame by frame (the others
    held where they are), the best of a 13 x 13 grid over +-3 prior sd ``sig[k]``, refined
    twice on grids 4x finer (to 1/32 of a prior sd)."""
    sig = np.asarray(sig, float)
    r = np.zeros((sig.size, 2))
    offs = np.arange(-6, 7)
    for k in range(sig.size):
        cx, cy, step = 0.0, 0.0, 0.5 * sig[k]
        for _ in range(3):
            gx, gy = np.meshgrid(cx + step * offs, cy + step * offs)
            rs = np.tile(r, (gx.size, 1, 1))
            rs[:, k, 0], rs[:, k, 1] = gx.ravel(), gy.ravel()
            v = np.asarray(score(rs), float)
            if not np.any(np.isfinite(v)):
                raise InputError(f"frame {k + 2}: no registration offset within 3 prior sd gives a finite likelihood")
            j = int(np.nanargmin(np.where(np.isfinite(v), v, np.inf)))
            cx, cy, step = float(gx.ravel()[j]), float(gy.ravel()[j]), step / 4
        r[k] = cx, cy
    return r


def register_frames(jl, sigma_pix, lo, hi, *, moves_lens=False):
    """Registration offsets of frames 2..F against frame 1 in a joint fit.

    Each frame ``k >= 2`` may sit ``r_k`` [pixels] off its nominal registration: its galaxy
    (and its lens, when ``moves_lens``: a lens placed from the sky through that frame's WCS)
    moves with it, with a Gaussian prior of sd ``sigma_pix`` per axis.  ``(theta_E, r)``
    minimise :func:`registration_objective` (dense designs): each frame's offset from the
    best of a 13 x 13 grid over +-3 prior sd at the registered best theta_E, refined twice
    on 4x finer grids, then damped Newton steps in all of them together.  Returns
    ``(jl_registered, r (F-1, 2) [pixels], info)``: the joint fit rebuilt at the offsets
    (its scan is the curve given them), and ``info`` with the offsets' errors, theta_E's
    error with the offsets marginalised (``sigma_theta_e``, from the Hessian of Phi) and the
    best fit with the frames as registered (``registered_fit``)."""
    F = len(jl.frames)
    if F < 2:
        raise InputError("registration offsets need at least two frames (frame 1 is the reference)")
    sig = np.broadcast_to(np.asarray(sigma_pix, float), (F - 1,)).copy()
    if not np.all(np.isfinite(sig) & (sig > 0)):
        raise InputError(f"the registration prior sd must be > 0 pixels, got {sigma_pix!r}")
    phi = registration_objective(jl, sig, moves_lens)
    on_grid = jax.jit(lambda t, rs: jax.lax.map(lambda r: phi(t, r), rs))
    registered = jl.best_fit(lo, hi)
    theta = registered.theta_e
    r = search_offsets(lambda rs: on_grid(jnp.asarray(theta), jnp.asarray(rs)), sig)
    # Newton in q = (theta_E, r) together (theta_E within the bracket)
    f = jax.jit(lambda q: phi(q[0], q[1:].reshape(F - 1, 2)))
    vg, hess = jax.jit(jax.value_and_grad(f)), jax.jit(jax.hessian(f))
    q = np.concatenate([[theta], r.ravel()])
    val, g = (np.asarray(x) for x in vg(jnp.asarray(q)))
    for _ in range(20):
        H = np.asarray(hess(jnp.asarray(q)))
        try:
            step = -np.linalg.solve(H, g) if np.all(np.linalg.eigvalsh(H) > 0) else -g / np.abs(np.diag(H))
        except np.linalg.LinAlgError:
            break
        if float(-g @ step) < 1e-8:
            break
        t = 1.0
        for _ in range(30):
            cand = q + t * step
            cand[0] = np.clip(cand[0], lo, hi)
            v = float(f(jnp.asarray(cand)))
            if np.isfinite(v) and v <= float(val):
                break
            t *= 0.5
        else:
            break
        q = cand
        val, g = (np.asarray(x) for x in vg(jnp.asarray(q)))
    H = np.asarray(hess(jnp.asarray(q)))
    r = q[1:].reshape(F - 1, 2)
    info = {"sigma_theta_e": float("nan"), "offsets_err": np.full((F - 1, 2), np.nan), "theta_e": float(q[0]),
            "registered_fit": registered}
    try:
        cov = 2.0 * np.linalg.inv(0.5 * (H + H.T))  # Phi = -2 ln(likelihood x prior)
        d = np.diag(cov)
        if np.all(d > 0):
            info["sigma_theta_e"] = float(np.sqrt(d[0]))
            info["offsets_err"] = np.sqrt(d[1:]).reshape(F - 1, 2)
    except np.linalg.LinAlgError:
        pass
    frames = list(jl.frames)
    for k in range(1, F):
        frames[k] = _with_registration(frames[k], r[k - 1], moves_lens)
    return JointLikelihood(frames), r, info


def _with_registration(f, r, moves_lens):
    """Frame ``f`` (a :class:`LensLikelihood`) with its galaxy (and lens, if ``moves_lens``)
    moved by ``r`` [pixels]."""
    ps = f.grid.pixscale
    b = replace(f.basis, cx=f.basis.cx + float(r[0]) * ps, cy=f.basis.cy + float(r[1]) * ps)
    z = (f.lens_pix[0] + float(r[0]), f.lens_pix[1] + float(r[1])) if moves_lens else tuple(f.lens_pix)
    return LensLikelihood(f.data, b, z, outside=f.outside, lens_light=f.lens_light, prior_sigma=f.prior_sigma,
                          method=f.method, theta_e_max=f.theta_e_max, order=f.order, eps_max=f.eps_max,
                          instrument=f.instrument, budget=f._budget)
