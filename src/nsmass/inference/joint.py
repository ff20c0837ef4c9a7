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
from .fit import LensLikelihood, ThetaFit, amplitude_with_theta_error, prior_precision, solve_dense
from .marginal import check_conditioning, solve_normal

__all__ = ["JointLikelihood", "joint_normal"]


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
