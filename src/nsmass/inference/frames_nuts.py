"""NUTS for several frames of one galaxy: the full model of :mod:`nsmass.model.frames` and
its collapsed twin (the shared coefficients marginalised over all frames at once: the
frames' normal equations add, :func:`~nsmass.inference.joint.joint_normal`).

``sample_frames(specs, counts)`` mirrors :func:`~nsmass.inference.nuts.sample_posterior`:
an analytic start (the joint best fit), the MAP by damped Newton, NUTS with the Laplace
mass matrix; :func:`frames_inference_data` writes the posterior (``lens_x``/``lens_y`` with
a ``frame`` dimension), the sampler statistics and each frame's counts.
"""

import time

import jax.numpy as jnp
import numpy as np
import numpyro

from ..data import Exposure
from ..errors import InputError
from ..model.frames import check_frame_specs, frames_lens_model, sample_frame_lenses
from ..model.bayes import sample_strength
from .collapsed import CollapsedLikelihood, strength_range
from .fit import LensLikelihood, prior_precision
from .joint import JointLikelihood, joint_normal
from .marginal import marginal_neg2lnl, solve_normal
from .nuts import MODELS, SampleResult, SamplerConfig, check_counts, find_map, run_nuts, strength_values

__all__ = ["FramesCollapsedLikelihood", "frames_collapsed_model", "sample_frames", "frames_inference_data",
           "joint_start"]


class FramesCollapsedLikelihood:
    """``ln p(all frames | theta_E, lens positions)`` with the shared coefficients (and each
    frame's lens flux) marginalised: each frame's :class:`CollapsedLikelihood` gives its
    normal equations, they are summed and solved once with the coefficient prior."""

    def __init__(self, specs, counts, variances=None, *, theta_max=None):
        variances = [None] * len(specs) if variances is None else list(variances)
        self.frames = [CollapsedLikelihood(s, c, v, theta_max=theta_max) for s, c, v in zip(specs, counts, variances)]
        s0 = specs[0]
        self.K = s0.basis.size
        self.flags = tuple(s.lens_light is not None for s in specs)
        prior = prior_precision(s0.coef_sigma, s0.basis)
        fl = [1.0 / float(s.lens_flux_sigma) ** 2 for s in specs if s.lens_light is not None]
        self.prior = jnp.concatenate([prior, jnp.asarray(fl)]) if fl else prior
        self.constant = sum(f.constant for f in self.frames)
        self.theta_max = min(f.theta_max for f in self.frames)
        self.skies = [float(s.sky) for s in specs]
        self.pixscales = [s.grid.pixscale for s in specs]

    def _normal(self, theta_e, lens_x, lens_y):
        parts = [f._normal3(theta_e, lens_x[k] * ps, lens_y[k] * ps, sky)
                 for k, (f, ps, sky) in enumerate(zip(self.frames, self.pixscales, self.skies))]
        return joint_normal(parts, self.K, self.flags)

    def marginal(self, theta_e, lens_x, lens_y):
        """:class:`~nsmass.inference.marginal.MarginalResult` at ``theta_E`` [arcsec] and the lens
        positions [pixels, one per frame]."""
        return solve_normal(*self._normal(theta_e, lens_x, lens_y), self.prior)

    def log_likelihood(self, theta_e, lens_x, lens_y):
        """Normalised ``ln p(frames | theta)``; ``-inf`` beyond a fast path's theta_E range or a
        free lens beyond its allowed disc (as :meth:`CollapsedLikelihood.log_likelihood`)."""
        neg2lnl, rcond = marginal_neg2lnl(*self._normal(theta_e, lens_x, lens_y), self.prior)
        ll = -0.5 * (neg2lnl + self.constant)
        ok = (theta_e <= self.theta_max * (1 + 1e-9)) & jnp.isfinite(rcond) & jnp.isfinite(neg2lnl)
        return jnp.where(ok, ll, -jnp.inf)


def frames_collapsed_model(specs, likelihood):
    """NumPyro model over the shared theta_E (mass, distance) and the frames' lens positions."""
    theta_e = sample_strength(specs[0])
    lens_x, lens_y = sample_frame_lenses(specs)
    numpyro.factor("marginal_likelihood", likelihood.log_likelihood(theta_e, lens_x, lens_y))


def _exposures(specs, counts, variances):
    out = []
    for s, c, v in zip(specs, counts, variances):
        var = np.maximum(c, 1.0) if v is None else np.asarray(v, float)
        out.append(Exposure(c - float(s.sky), var, s.grid.pixscale, s.mask))
    return out


def joint_start(specs, counts, variances=None):
    """The joint best fit at the prior lens positions (a free lens nudged off a pixel
    centre): ``(JointLikelihood, FitResult, lo, hi)``."""
    from .nuts import _off_centre

    variances = [None] * len(specs) if variances is None else list(variances)
    st = specs[0].strength
    t_hi = st.hi if st.param == "theta_e" else 0.05
    frames = []
    for s, ex in zip(specs, _exposures(specs, counts, variances)):
        z = (s.lens.x, s.lens.y) if s.lens.fixed or not s.grid.contains(s.lens.x, s.lens.y) else _off_centre(s)
        frames.append(LensLikelihood(ex, s.basis, z, prior_sigma=s.coef_sigma, theta_e_max=t_hi,
                                     instrument=s.instrument, lens_light=s.lens_light,
                                     outside=not s.grid.contains(*z)))
    jl = JointLikelihood(frames)
    lo = max(st.lo, 1e-3 * t_hi) if st.param == "theta_e" else 1e-3 * t_hi
    return jl, jl.best_fit(lo, t_hi * 0.999), lo, t_hi


def sample_frames(specs, counts, *, model="collapsed", config=SamplerConfig(), variances=None):
    """NUTS over several frames (``counts``: a list of raw counts, one per frame)."""
    if model not in MODELS:
        raise InputError(f"model must be one of {MODELS}, got {model!r}")
    specs = check_frame_specs(specs)
    if len(counts) != len(specs):
        raise InputError(f"{len(specs)} frames need {len(specs)} images of counts, got {len(counts)}")
    counts = [check_counts(s, c, model, f"frame {k + 1}") for k, (s, c) in enumerate(zip(specs, counts))]
    wall = {}
    t0 = time.perf_counter()
    jl, fit, lo, t_hi = joint_start(specs, counts, variances)
    theta = float(np.clip(fit.theta_e, lo * 1.01 + 1e-12, t_hi * 0.99))
    init = strength_values(specs[0], theta)
    if any(not s.lens.fixed for s in specs):
        init["lens_x_std"] = np.zeros(len(specs))
        init["lens_y_std"] = np.zeros(len(specs))
    lk = None
    if model == "full":
        a = np.asarray(jl.evaluate(theta).coef)
        init["coef"] = a[: specs[0].basis.size]
        if any(jl.flags):
            init["lens_flux"] = a[specs[0].basis.size:]
        model_fn, kwargs = frames_lens_model, {"specs": specs, "data": [jnp.asarray(c) for c in counts]}
    else:
        from .collapsed import free_lens_fast
        from .nuts import THETA_CAP_SIGMAS

        # as for one frame: the fast paths' cost bounded by a cap on theta_E (twice the
        # headroom with a free lens); through a PSF a free lens is dense and uncapped
        cap = None
        if np.isfinite(fit.sigma_laplace) and all(s.lens.fixed or free_lens_fast(s) for s in specs):
            width = THETA_CAP_SIGMAS * max(fit.sigma_laplace, fit.err_plus)
            cap = fit.theta_e + width * (1.0 if all(s.lens.fixed for s in specs) else 2.0)
        lk = FramesCollapsedLikelihood(specs, counts, variances, theta_max=cap)
        model_fn, kwargs = frames_collapsed_model, {"specs": specs, "likelihood": lk}
    z_map, H, order, pot, constrain = find_map(model_fn, kwargs, init)
    map_values = {k: np.asarray(v) for k, v in constrain(z_map).items()}
    wall["map_s"] = time.perf_counter() - t0
    cov, mcmc, n_warm, split, t1, t3 = run_nuts(pot, constrain, z_map, H, config, forward=model == "collapsed")
    wall.update({"warmup_s": split - t1, "sampling_s": t3 - split} if split else {"chains_s": t3 - t1})
    notes = []
    if lk is not None and lk.theta_max < strength_range(specs[0]):
        th = np.asarray(mcmc.get_samples()["theta_e"])
        if np.mean(th > lk.theta_max - 0.25 * (lk.theta_max - fit.theta_e)) > 0.001:
            notes.append(f"collapsed model: draws reach the theta_E cap {lk.theta_max:.5g}\" of its fast path: "
                         "rerun with --model full")
    n_samp = np.asarray(mcmc.get_extra_fields(group_by_chain=True)["num_steps"]).reshape(config.chains, -1).sum(1)
    res = SampleResult(mcmc, model, specs, counts, config, map_values, cov, order, n_warm, n_samp, wall, lk, notes)
    res.joint_fit = fit
    return res


def frames_inference_data(result, extra_attrs=None):
    """ArviZ ``InferenceData`` of :func:`sample_frames`: ``posterior`` (``theta_e``, ``mass``,
    ``distance``, ``parallax``, ``lens_x``/``lens_y`` with dim ``frame``, ``coef`` with dim
    ``shapelet`` for the full model, ``lens_flux`` with dim ``frame_with_light``),
    ``sample_stats`` and ``observed_data`` (``counts_1``, ``counts_2``, ...).  No posterior
    predictive for several frames yet."""
    import json

    import arviz as az

    from .. import __version__
    from .posterior import _STATS, tree_depth

    samples = result.samples()
    post = {k: v for k, v in samples.items() if not k.endswith("_std")}
    ef = result.extra_fields()
    stats = {_STATS[k]: v for k, v in ef.items() if k in _STATS}
    stats["tree_depth"] = tree_depth(ef["num_steps"])
    stats["lp"] = -ef["potential_energy"]
    dims = {"lens_x": ["frame"], "lens_y": ["frame"], "coef": ["shapelet"], "lens_flux": ["frame_with_light"]}
    observed = {f"counts_{k + 1}": np.asarray(c) for k, c in enumerate(result.counts)}
    for k in range(len(result.counts)):
        dims[f"counts_{k + 1}"] = [f"y_{k + 1}", f"x_{k + 1}"]
    idata = az.from_dict(posterior=post, sample_stats=stats, observed_data=observed,
                         dims={k: v for k, v in dims.items() if k in post or k in observed})
    attrs = {"nsmass_version": __version__, "nsmass_model": result.model, "nsmass_frames": len(result.spec),
             "nsmass_spec": json.dumps([s.to_dict() for s in result.spec]),
             "nsmass_sampler": json.dumps(result.config.to_dict()),
             "nsmass_wall_s": json.dumps(result.wall_s),
             "units": "theta_e arcsec; mass Msun; distance pc; parallax mas; lens_x/lens_y pixels from each frame's "
                      "central pixel; counts photons per pixel"}
    attrs.update(extra_attrs or {})
    for name in idata.groups():
        idata[name].attrs.update(attrs)
    return idata
