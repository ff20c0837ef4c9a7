"""Several frames of one galaxy in the NumPyro model (issue 10, point 3).

One :class:`~nsmass.model.bayes.LensModelSpec` per frame -- its grid, PSF, variance, mask,
known sky, lens prior and the shared basis centred on the galaxy's position in that frame
-- and one model over all of them::

    coef     ~ Normal(0, coef_sigma)                  shared (the galaxy is fixed on the sky;
                                                      or the order law of coef_hyperprior)
    theta_e  ~ StrengthPrior (mass, distance)         shared
    plate over frames:
        lens_x_std, lens_y_std ~ Normal(0, 1)         (only when some frame's lens is free)
        lens_x, lens_y = prior centre + S (std)       [pixels], deterministic, dim ``frame``
        lens_flux ~ Normal(0, lens_flux_sigma)        frames with lens light
    plate over frames 2..F (with a registration prior):
        reg_x_std, reg_y_std ~ Normal(0, 1)
        reg_x, reg_y = sigma_reg x std                [pixels], deterministic, dim ``frame_reg``
    counts_k ~ Poisson(frame_image_k + sky_k)         one site per frame (``counts_1``, ...)

``S`` is a square root of the lens positions' prior covariance: diagonal (each frame's own
``sigma_pix``) by default, or the full ``(2F, 2F)`` covariance of :class:`FramesPrior`
(:func:`nsmass.observation.epochs.lens_covariance`: a pulsar's timing errors at the reference epoch
move the lens in all frames together -- the positions tied by the proper motion).

A registration offset ``reg_k`` is where frame ``k``'s pixel grid really lies relative to
frame 1's, beyond what its WCS (or the frames' registration) says: the galaxy is drawn
``reg_k`` from its predicted position, and so is the lens when its position came from the
sky through the same WCS (``registration_moves_lens``); frame 1 is the reference.  Frames
must agree on the basis (scale, order, kind), the coefficient prior, the strength and
distance priors; the sky of every frame must be known.
"""

from dataclasses import dataclass


import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from ..errors import InputError
from .bayes import LensModelSpec, frame_image, observe, sample_coefficients, sample_strength

__all__ = ["FramesPrior", "check_frame_specs", "sample_frame_lenses", "frames_lens_model"]


@dataclass(frozen=True, eq=False)
class FramesPrior:
    """The joint prior of the frames' lens positions and registration offsets [pixels].

    ``lens_cov``: ``(2F, 2F)`` covariance of the lens positions, ordered ``(x_1..x_F,
    y_1..y_F)`` (None: independent, each frame's ``spec.lens.sigma_pix``).
    ``registration_sigma_pix``: prior sd, per axis, of each of frames 2..F's registration
    offset relative to frame 1 (0: none), one for all or one per frame 2..F.  ``registration_moves_lens``: the lens positions
    came from the sky through the frames' WCSs, so a frame's registration offset moves its
    lens as well as its galaxy."""

    lens_cov: object = None
    registration_sigma_pix: float = 0.0
    registration_moves_lens: bool = False

    def __post_init__(self):
        r = self.registration_sigma_pix
        try:
            v = np.asarray(r, float)
        except (TypeError, ValueError):
            v = np.asarray(np.nan)
        if v.ndim > 1 or not np.all(np.isfinite(v) & (v >= 0)):
            raise InputError(f"the registration prior sd must be finite and >= 0 pixels, got {r!r}")
        object.__setattr__(self, "registration_sigma_pix", float(v) if v.ndim == 0 else tuple(v.tolist()))
        if self.lens_cov is not None:
            c = np.asarray(self.lens_cov, float)
            if c.ndim != 2 or c.shape[0] != c.shape[1] or c.shape[0] % 2 or not np.all(np.isfinite(c)):
                raise InputError("the lens positions' covariance must be a finite (2F, 2F) matrix")
            if not np.allclose(c, c.T, rtol=1e-9, atol=1e-15 * max(1.0, np.abs(c).max())):
                raise InputError("the lens positions' covariance must be symmetric")
            if np.linalg.eigvalsh(c).min() < -1e-9 * max(1e-30, np.abs(c).max()):
                raise InputError("the lens positions' covariance is not positive semi-definite")
            object.__setattr__(self, "lens_cov", c)

    @property
    def registration(self):
        return bool(np.any(np.asarray(self.registration_sigma_pix) > 0))

    def lens_sqrt(self, specs):
        """``S`` with ``S S^T`` = the lens positions' covariance, ``(2F, 2F)`` (a symmetric
        square root: a fixed or perfectly correlated direction needs no Cholesky)."""
        F = len(specs)
        if self.lens_cov is None:
            sig = np.asarray([float(s.lens.sigma_pix) for s in specs])
            return np.diag(np.concatenate([sig, sig]))
        if self.lens_cov.shape != (2 * F, 2 * F):
            raise InputError(f"{F} frames need a ({2 * F}, {2 * F}) lens covariance, got {self.lens_cov.shape}")
        w, v = np.linalg.eigh(self.lens_cov)
        return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T

    def to_dict(self):
        return {"lens_cov": None if self.lens_cov is None else self.lens_cov.tolist(),
                "registration_sigma_pix": self.registration_sigma_pix,
                "registration_moves_lens": self.registration_moves_lens}


def check_frame_specs(specs):
    """The frames' specs, checked for what they must share; returns a tuple."""
    specs = tuple(specs)
    if not specs:
        raise InputError("no frames given")
    if not all(isinstance(s, LensModelSpec) for s in specs):
        raise InputError("every frame needs a nsmass.model.bayes.LensModelSpec")
    s0 = specs[0]
    for i, s in enumerate(specs[1:], 2):
        b, b0 = s.basis, s0.basis
        if (b.beta, b.n_max, b.kind) != (b0.beta, b0.n_max, b0.kind):
            raise InputError(f"frame {i} uses a different shapelet basis from frame 1's: the frames share one set "
                             "of coefficients")
        if not np.array_equal(np.broadcast_to(np.asarray(s.coef_sigma, float), (b.size,)),
                              np.broadcast_to(np.asarray(s0.coef_sigma, float), (b.size,))):
            raise InputError(f"frame {i} has a different coefficient prior from frame 1's")
        if s.coef_hyperprior != s0.coef_hyperprior:
            raise InputError(f"frame {i} has a different coefficient hyperprior from frame 1's")
        d = None if s.distance is None else s.distance.to_dict()
        d0 = None if s0.distance is None else s0.distance.to_dict()
        if (s.strength.to_dict(), d, s.source_distance_pc) != (s0.strength.to_dict(), d0, s0.source_distance_pc):
            raise InputError(f"frame {i} has different strength or distance priors from frame 1's: they are shared")
    for i, s in enumerate(specs, 1):
        if not s.sky_known:
            raise InputError(f"frame {i}: a sampled sky is not supported with several frames; give each frame's sky")
    if all(not s.grid.contains(s.lens.x, s.lens.y) for s in specs):
        raise InputError("the lens falls outside every frame: there is no lensed image to fit")
    return specs


def sample_frame_lenses(specs, prior=None):
    """``(lens_x, lens_y, reg_x, reg_y)`` [pixels], each ``(F,)``: the prior centres plus
    ``S`` x standard normals in a plate over frames (non-centred: a fixed frame's ``std``
    does not enter), and the registration offsets (0 for frame 1, and for all without a
    registration prior)."""
    prior = FramesPrior() if prior is None else prior
    F = len(specs)
    cx = jnp.asarray([float(s.lens.x) for s in specs])
    cy = jnp.asarray([float(s.lens.y) for s in specs])
    rx = ry = jnp.zeros(F)
    if prior.registration:
        with numpyro.plate("frame_reg", F - 1):
            vx = numpyro.sample("reg_x_std", dist.Normal(0.0, 1.0))
            vy = numpyro.sample("reg_y_std", dist.Normal(0.0, 1.0))
        r = jnp.broadcast_to(jnp.asarray(prior.registration_sigma_pix, float), (F - 1,))
        rx = numpyro.deterministic("reg_x", r * vx)
        ry = numpyro.deterministic("reg_y", r * vy)
        rx, ry = jnp.concatenate([jnp.zeros(1), rx]), jnp.concatenate([jnp.zeros(1), ry])
        if prior.registration_moves_lens:
            cx, cy = cx + rx, cy + ry
    if all(s.lens.fixed for s in specs) and prior.lens_cov is None:
        return numpyro.deterministic("lens_x", cx), numpyro.deterministic("lens_y", cy), rx, ry
    S = jnp.asarray(prior.lens_sqrt(specs))
    with numpyro.plate("frame", F):
        ux = numpyro.sample("lens_x_std", dist.Normal(0.0, 1.0))
        uy = numpyro.sample("lens_y_std", dist.Normal(0.0, 1.0))
    d = S @ jnp.concatenate([ux, uy])
    return numpyro.deterministic("lens_x", cx + d[:F]), numpyro.deterministic("lens_y", cy + d[F:]), rx, ry


def frames_lens_model(specs, data=None, prior=None, images=False):
    """The full model of several frames; ``data``: a list of raw counts per frame, or None;
    ``prior``: a :class:`FramesPrior` (default: independent lens positions, no registration
    offsets); ``images``: record each frame's model image (``model_image_1``, ...)."""
    s0 = specs[0]
    coef = sample_coefficients(s0)
    theta_e = sample_strength(s0)
    lens_x, lens_y, reg_x, reg_y = sample_frame_lenses(specs, prior)
    lit = [k for k, s in enumerate(specs) if s.lens_light is not None]
    flux = {}
    if lit:
        with numpyro.plate("frame_with_light", len(lit)):
            f = numpyro.sample("lens_flux", dist.Normal(0.0, jnp.asarray([float(specs[k].lens_flux_sigma)
                                                                          for k in lit])))
        flux = {k: f[j] for j, k in enumerate(lit)}
    for k, s in enumerate(specs):
        ps = s.grid.pixscale
        mu = frame_image(s, coef, lens_x[k] * ps, lens_y[k] * ps, theta_e, flux.get(k),
                         source_shift=(reg_x[k] * ps, reg_y[k] * ps))
        if images:
            numpyro.deterministic(f"model_image_{k + 1}", mu)
        observe(s, mu, float(s.sky), None if data is None else data[k], f"counts_{k + 1}")
