"""Several frames of one galaxy in the NumPyro model (issue 10, point 3).

One :class:`~nsmass.model.bayes.LensModelSpec` per frame -- its grid, PSF, variance, mask,
known sky, lens prior and the shared basis centred on the galaxy's position in that frame
-- and one model over all of them::

    coef     ~ Normal(0, coef_sigma)                  shared (the galaxy is fixed on the sky)
    theta_e  ~ StrengthPrior (mass, distance)         shared
    plate over frames:
        lens_x_std, lens_y_std ~ Normal(0, 1)         (only when some frame's lens is free)
        lens_x, lens_y = prior centre + sigma x std   [pixels], deterministic, dim ``frame``
        lens_flux ~ Normal(0, lens_flux_sigma)        frames with lens light
    counts_k ~ Poisson(frame_image_k + sky_k)         one site per frame (``counts_1``, ...)

The lens positions are independent across frames a priori (each frame's prior is its own
epoch's timing error (+) frame tie); the correlation a shared position error at the
reference epoch would carry is not modelled.  Frames must agree on the basis (scale,
order, kind), the coefficient prior, the strength and distance priors; the sky of every
frame must be known.
"""

import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from ..errors import InputError
from .bayes import LensModelSpec, frame_image, observe, sample_strength

__all__ = ["check_frame_specs", "sample_frame_lenses", "frames_lens_model"]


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


def sample_frame_lenses(specs):
    """``(lens_x, lens_y)`` [pixels], each ``(F,)``: the prior centres plus sigma x a standard
    normal in a plate over frames (non-centred: a fixed frame's ``std`` does not enter)."""
    cx = jnp.asarray([float(s.lens.x) for s in specs])
    cy = jnp.asarray([float(s.lens.y) for s in specs])
    sig = jnp.asarray([float(s.lens.sigma_pix) for s in specs])
    if all(s.lens.fixed for s in specs):
        return numpyro.deterministic("lens_x", cx), numpyro.deterministic("lens_y", cy)
    with numpyro.plate("frame", len(specs)):
        ux = numpyro.sample("lens_x_std", dist.Normal(0.0, 1.0))
        uy = numpyro.sample("lens_y_std", dist.Normal(0.0, 1.0))
    return numpyro.deterministic("lens_x", cx + sig * ux), numpyro.deterministic("lens_y", cy + sig * uy)


def frames_lens_model(specs, data=None):
    """The full model of several frames; ``data``: a list of raw counts per frame, or None."""
    s0 = specs[0]
    sigma = jnp.broadcast_to(jnp.asarray(s0.coef_sigma, float), (s0.basis.size,))
    coef = numpyro.sample("coef", dist.Normal(0.0, sigma).to_event(1))
    theta_e = sample_strength(s0)
    lens_x, lens_y = sample_frame_lenses(specs)
    lit = [k for k, s in enumerate(specs) if s.lens_light is not None]
    flux = {}
    if lit:
        with numpyro.plate("frame_with_light", len(lit)):
            f = numpyro.sample("lens_flux", dist.Normal(0.0, jnp.asarray([float(specs[k].lens_flux_sigma)
                                                                          for k in lit])))
        flux = {k: f[j] for j, k in enumerate(lit)}
    for k, s in enumerate(specs):
        ps = s.grid.pixscale
        mu = frame_image(s, coef, lens_x[k] * ps, lens_y[k] * ps, theta_e, flux.get(k))
        observe(s, mu, float(s.sky), None if data is None else data[k], f"counts_{k + 1}")
