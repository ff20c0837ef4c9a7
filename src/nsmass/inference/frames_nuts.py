"""NUTS for several frames of one galaxy: the full model of :mod:`nsmass.model.frames` and
its collapsed twin (the shared coefficients marginalised over all frames at once: the
frames' normal equations add, :func:`~nsmass.inference.joint.joint_normal`).

``sample_frames(specs, counts)`` mirrors :func:`~nsmass.inference.nuts.sample_posterior`:
an analytic start (the joint best fit), the MAP by damped Newton, NUTS with the Laplace
mass matrix; :func:`frames_inference_data` writes the posterior (``lens_x``/``lens_y`` with
a ``frame`` dimension), the sampler statistics and each frame's counts.
"""

import time

import jax
import jax.numpy as jnp
import numpy as np
import numpyro

from ..errors import InputError
from ..model.bayes import HYPER_SITES, initial_coefficients, sample_strength
from ..model.core.poisson import poisson
from ..model.frames import check_frame_specs, frames_lens_model, sample_frame_lenses
from ..observation.exposure import Exposure
from .collapsed import CollapsedLikelihood, strength_range
from .fit import LensLikelihood, prior_precision
from .joint import JointLikelihood, joint_normal, search_offsets
from .marginal import marginal_neg2lnl, solve_normal
from .nuts import MODELS, SampleResult, SamplerConfig, check_counts, find_map, run_nuts, strength_values

# N_pix x K up to which a free lens's dense design is cheaper than building its series
SMALL_DENSE = 250_000

__all__ = ["FramesCollapsedLikelihood", "frames_collapsed_model", "sample_frames", "frames_inference_data",
           "frames_posterior_predictive", "joint_start", "registration_start"]


class FramesCollapsedLikelihood:
    """``ln p(all frames | theta_E, lens positions)`` with the shared coefficients (and each
    frame's lens flux) marginalised: each frame's :class:`CollapsedLikelihood` gives its
    normal equations, they are summed and solved once with the coefficient prior."""

    def __init__(self, specs, counts, variances=None, *, theta_max=None, registration=False, dense_free=False):
        variances = [None] * len(specs) if variances is None else list(variances)
        # with registration offsets frames 2..F take the dense design (their galaxy moves)
        self.registration = bool(registration)
        self.frames = [CollapsedLikelihood(s, c, v, theta_max=theta_max, source_shift=self.registration and k > 0,
                                           dense_free=dense_free)
                       for k, (s, c, v) in enumerate(zip(specs, counts, variances))]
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

    def _normal(self, theta_e, lens_x, lens_y, reg_x=None, reg_y=None):
        parts = []
        for k, (f, ps, sky) in enumerate(zip(self.frames, self.pixscales, self.skies)):
            args = (theta_e, lens_x[k] * ps, lens_y[k] * ps, sky)
            if self.registration and k > 0:
                args = args + ((reg_x[k] * ps, reg_y[k] * ps),)
            parts.append(f._normal3(*args))
        return joint_normal(parts, self.K, self.flags)

    def marginal(self, theta_e, lens_x, lens_y, reg_x=None, reg_y=None):
        """:class:`~nsmass.inference.marginal.MarginalResult` at ``theta_E`` [arcsec], the lens
        positions and (with registration) the frames' registration offsets [pixels, one per
        frame, frame 1's 0]."""
        return solve_normal(*self._normal(theta_e, lens_x, lens_y, reg_x, reg_y), self.prior)

    def log_likelihood(self, theta_e, lens_x, lens_y, reg_x=None, reg_y=None):
        """Normalised ``ln p(frames | theta)``; ``-inf`` beyond a fast path's theta_E range or a
        free lens beyond its allowed disc (as :meth:`CollapsedLikelihood.log_likelihood`)."""
        neg2lnl, rcond = marginal_neg2lnl(*self._normal(theta_e, lens_x, lens_y, reg_x, reg_y), self.prior)
        ll = -0.5 * (neg2lnl + self.constant)
        ok = (theta_e <= self.theta_max * (1 + 1e-9)) & jnp.isfinite(rcond) & jnp.isfinite(neg2lnl)
        return jnp.where(ok, ll, -jnp.inf)


def frames_collapsed_model(specs, likelihood, prior=None):
    """NumPyro model over the shared theta_E (mass, distance), the frames' lens positions and
    (with a registration prior) registration offsets."""
    theta_e = sample_strength(specs[0])
    lens_x, lens_y, reg_x, reg_y = sample_frame_lenses(specs, prior)
    numpyro.factor("marginal_likelihood", likelihood.log_likelihood(theta_e, lens_x, lens_y, reg_x, reg_y))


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


def _lens_at(specs, prior, rx, ry):
    """The lens positions [pixels] at the prior centres, moved with the frames' registration
    offsets where the prior says the lens moves with its frame."""
    m = 1.0 if prior.registration_moves_lens else 0.0
    return (np.array([s.lens.x for s in specs]) + m * rx, np.array([s.lens.y for s in specs]) + m * ry)


def registration_start(lk, specs, prior, theta, lo, hi):
    """A start for sampling with registration offsets: ``(theta_E, reg_x, reg_y)`` [arcsec,
    pixels (frame 1's 0)].  Each frame's offset from the best of a 13 x 13 grid over +-3
    prior sd of the joint marginal (the other frames held registered), refined twice on
    grids 4x finer (to 1/32 of a prior sd), then theta_E by a bounded 1-D search at those
    offsets; the MAP's Newton steps polish all of them.  Sequential evaluations
    (``lax.map``): one design matrix at a time in memory."""
    from scipy.optimize import minimize_scalar

    F = len(specs)
    sig = np.broadcast_to(np.asarray(prior.registration_sigma_pix, float), (F - 1,))

    @jax.jit
    def grid_ll(t, rxs, rys):
        def one(r):
            return lk.log_likelihood(t, *_lens_at(specs, prior, r[0], r[1]), r[0], r[1])
        return jax.lax.map(one, (rxs, rys))

    def score(rs):  # frame 1 is the reference: its offset is 0
        z = np.zeros((rs.shape[0], 1))
        rxs, rys = np.hstack([z, rs[:, :, 0]]), np.hstack([z, rs[:, :, 1]])
        return -np.asarray(grid_ll(theta, jnp.asarray(rxs), jnp.asarray(rys)))

    r = search_offsets(score, sig)
    rx, ry = np.concatenate([[0.0], r[:, 0]]), np.concatenate([[0.0], r[:, 1]])
    lx, ly = _lens_at(specs, prior, rx, ry)
    f = jax.jit(lambda t: -lk.log_likelihood(t, lx, ly, rx, ry))
    r = minimize_scalar(lambda t: float(f(t)), bounds=(lo, hi * 0.999), method="bounded",
                        options={"xatol": 1e-4 * theta})
    return float(r.x), rx, ry


def sample_frames(specs, counts, *, model="collapsed", config=SamplerConfig(), variances=None, prior=None):
    """NUTS over several frames (``counts``: a list of raw counts, one per frame); ``prior``: a
    :class:`~nsmass.model.frames.FramesPrior` (the lens positions' joint covariance, the
    registration offsets), default independent lens positions and no registration offsets."""
    from ..model.frames import FramesPrior

    prior = FramesPrior() if prior is None else prior
    if prior.registration and len(specs) < 2:
        raise InputError("registration offsets need at least two frames (frame 1 is the reference)")
    if model not in MODELS:
        raise InputError(f"model must be one of {MODELS}, got {model!r}")
    specs = check_frame_specs(specs)
    if len(counts) != len(specs):
        raise InputError(f"{len(specs)} frames need {len(specs)} images of counts, got {len(counts)}")
    counts = [check_counts(s, c, model, f"frame {k + 1}", config.mass_matrix) for k, (s, c) in enumerate(zip(specs, counts))]
    wall = {}
    t0 = time.perf_counter()
    jl, fit, lo, t_hi = joint_start(specs, counts, variances)
    theta = float(np.clip(fit.theta_e, lo * 1.01 + 1e-12, t_hi * 0.99))
    init = strength_values(specs[0], theta)
    if any(not s.lens.fixed for s in specs) or prior.lens_cov is not None:
        init["lens_x_std"] = np.zeros(len(specs))
        init["lens_y_std"] = np.zeros(len(specs))
    lk = None
    if prior.registration:  # the joint fit held the frames registered: search the offsets first
        # (for the full model's start a small problem skips the free-lens series: its table
        # build costs more than ~500 dense evaluations there)
        small = max(s.grid.npix * s.basis.size for s in specs) <= SMALL_DENSE
        lk = FramesCollapsedLikelihood(specs, counts, variances, registration=True,
                                       dense_free=model == "full" and small)
        theta, rx, ry = registration_start(lk, specs, prior, theta, lo, t_hi)
        init = strength_values(specs[0], theta) | {k: v for k, v in init.items() if k.startswith("lens_")}
        sig = np.broadcast_to(np.asarray(prior.registration_sigma_pix, float), (len(specs) - 1,))
        init["reg_x_std"], init["reg_y_std"] = rx[1:] / sig, ry[1:] / sig
    if model == "full":
        a = np.asarray(jl.evaluate(theta).coef if lk is None else
                       jax.jit(lk.marginal)(theta, *_lens_at(specs, prior, rx, ry), rx, ry).coef)
        init.update(initial_coefficients(specs[0], a[: specs[0].basis.size]))
        if any(jl.flags):
            init["lens_flux"] = a[specs[0].basis.size:]
        model_fn, kwargs = frames_lens_model, {"specs": specs, "data": [jnp.asarray(c) for c in counts],
                                               "prior": prior}
    else:
        from .collapsed import free_lens_fast
        from .nuts import THETA_CAP_SIGMAS

        # as for one frame: the fast paths' cost bounded by a cap on theta_E (twice the
        # headroom with a free lens); through a PSF a free lens is dense and uncapped
        cap = None  # (with registration offsets none: the registered joint fit is no guide to theta_E)
        if lk is None and np.isfinite(fit.sigma_laplace) and all(s.lens.fixed or free_lens_fast(s) for s in specs):
            width = THETA_CAP_SIGMAS * max(fit.sigma_laplace, fit.err_plus)
            cap = fit.theta_e + width * (1.0 if all(s.lens.fixed for s in specs) else 2.0)
        if lk is None:
            lk = FramesCollapsedLikelihood(specs, counts, variances, theta_max=cap)
        elif variances is not None:  # the start used raw-count variances; sample with the given ones
            lk = FramesCollapsedLikelihood(specs, counts, variances, registration=True)
        model_fn, kwargs = frames_collapsed_model, {"specs": specs, "likelihood": lk, "prior": prior}
    hyper = model == "full" and specs[0].coef_hyperprior is not None
    z_map, H, order, pot, constrain = find_map(model_fn, kwargs, init, hold=HYPER_SITES if hyper else (),
                                               hessian=config.mass_matrix == "laplace")
    map_values = {k: np.asarray(v) for k, v in constrain(z_map).items()}
    wall["map_s"] = time.perf_counter() - t0
    cov, mcmc, n_warm, split, t1, t3 = run_nuts(pot, constrain, z_map, H, config, forward=model == "collapsed",
                                                adapt=hyper)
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
    res.frames_prior = prior
    return res


def frames_posterior_predictive(result, ppc_draws=200, seed=1):
    """Replicated counts and model images of every frame at posterior draws:
    ``{"counts_k", "model_image_k"}`` arrays ``(chain, draw, ny_k, nx_k)`` and the draw index.
    Full model: the model run forward at the draws.  Collapsed model: the shared
    coefficients (and lens fluxes) drawn from their joint Gaussian conditional given each
    draw's theta_E, lens positions and registration offsets (all frames' normal equations
    summed), each frame's image from its own design, its noise from its own likelihood."""
    from numpyro.infer import Predictive

    from ..model.bayes import RATE_FLOOR
    from ..model.design import telescope_design
    from ..model.frames import frames_lens_model
    from .marginal import gaussian_amplitudes
    from .posterior import _thin_index, _weights

    samples = result.samples()
    chains, n_draws = next(iter(samples.values())).shape[:2]
    idx = _thin_index(n_draws, np.ceil(ppc_draws / chains))
    flat = {k: v[:, idx].reshape((-1,) + v.shape[2:]) for k, v in samples.items()}
    specs, prior, F = result.spec, result.frames_prior, len(result.spec)
    key = jax.random.PRNGKey(seed)
    if result.model == "full":
        sites = [f"counts_{k + 1}" for k in range(F)] + [f"model_image_{k + 1}" for k in range(F)]
        pred = Predictive(frames_lens_model, posterior_samples=flat, return_sites=sites)
        out = {k: np.asarray(v) for k, v in pred(key, specs=specs, data=None, prior=prior, images=True).items()}
    else:
        lk, K = result.likelihood, specs[0].basis.size
        n = flat["theta_e"].shape[0]
        zeros = np.zeros((n, F))
        lx, ly = flat["lens_x"], flat["lens_y"]
        rx = np.concatenate([np.zeros((n, 1)), flat["reg_x"]], 1) if "reg_x" in flat else zeros
        ry = np.concatenate([np.zeros((n, 1)), flat["reg_y"]], 1) if "reg_y" in flat else zeros
        ws = [jnp.asarray(_weights(s, f.variance).ravel()) for s, f in zip(specs, lk.frames)]

        def one(a):
            t, x, y, u, v, k = a
            keys = jax.random.split(k, F + 1)
            _, amp = gaussian_amplitudes(*lk._normal(t, x, y, u, v)[:2], lk.prior, keys[0])
            reps, mus, j = [], [], K
            for f, s in enumerate(specs):
                ps = s.grid.pixscale
                L = telescope_design(s.grid, s.basis, x[f] * ps, y[f] * ps, t, s.instrument, s.lens_light,
                                     (u[f] * ps, v[f] * ps))
                a_f = amp[:K]
                if s.lens_light is not None:
                    a_f = jnp.concatenate([a_f, amp[j:j + 1]])
                    j += 1
                mu = L @ a_f
                sky, w = float(s.sky), ws[f]
                if s.likelihood == "poisson":
                    rep = poisson(keys[f + 1], jnp.maximum(mu + sky, RATE_FLOOR))
                else:
                    rep = mu + sky + jnp.sqrt(1.0 / jnp.where(w > 0, w, 1.0)) * jax.random.normal(keys[f + 1],
                                                                                              mu.shape, mu.dtype)
                reps.append(rep.reshape(s.grid.shape))
                mus.append(mu.reshape(s.grid.shape))
            return tuple(reps), tuple(mus)

        args = tuple(jnp.asarray(v) for v in (flat["theta_e"], lx, ly, rx, ry)) + (jax.random.split(key, n),)
        reps, mus = jax.lax.map(jax.jit(one), args)
        out = {f"counts_{f + 1}": np.asarray(reps[f]) for f in range(F)}
        out.update({f"model_image_{f + 1}": np.asarray(mus[f]) for f in range(F)})
    out = {k: v.reshape((chains, idx.size) + v.shape[1:]) for k, v in out.items()}
    return out, idx


def frames_inference_data(result, extra_attrs=None, ppc_draws=0, seed=1):
    """ArviZ ``InferenceData`` of :func:`sample_frames`: ``posterior`` (``theta_e``, ``mass``,
    ``distance``, ``parallax``, ``lens_x``/``lens_y`` with dim ``frame``, ``coef`` with dim
    ``shapelet`` for the full model, ``lens_flux`` with dim ``frame_with_light``),
    ``sample_stats``, ``observed_data`` (``counts_1``, ``counts_2``, ...) and, with
    ``ppc_draws``, ``posterior_predictive`` (``counts_k``, ``model_image_k`` at that many
    draws, :func:`frames_posterior_predictive`)."""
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
    dims = {"lens_x": ["frame"], "lens_y": ["frame"], "coef": ["shapelet"], "lens_flux": ["frame_with_light"],
            "reg_x": ["frame_reg"], "reg_y": ["frame_reg"]}
    observed = {f"counts_{k + 1}": np.asarray(c) for k, c in enumerate(result.counts)}
    for k in range(len(result.counts)):
        dims[f"counts_{k + 1}"] = [f"y_{k + 1}", f"x_{k + 1}"]
    groups = dict(posterior=post, sample_stats=stats, observed_data=observed)
    if ppc_draws:
        ppc, idx = frames_posterior_predictive(result, ppc_draws, seed)
        groups["posterior_predictive"] = ppc
        for k in range(len(result.counts)):
            dims[f"model_image_{k + 1}"] = [f"y_{k + 1}", f"x_{k + 1}"]
    idata = az.from_dict(**groups, dims={k: v for k, v in dims.items()
                                         if k in post or k in observed or k in groups.get("posterior_predictive", {})})
    if ppc_draws:  # the predictive is at a thinned subset of the draws
        idata.posterior_predictive = idata.posterior_predictive.assign_coords(draw=idx)
    attrs = {"nsmass_version": __version__, "nsmass_model": result.model, "nsmass_frames": len(result.spec),
             "nsmass_spec": json.dumps([s.to_dict() for s in result.spec]),
             "nsmass_sampler": json.dumps(result.config.to_dict()),
             "nsmass_wall_s": json.dumps(result.wall_s),
             "nsmass_frames_prior": json.dumps(result.frames_prior.to_dict()),
             "units": "theta_e arcsec; mass Msun; distance pc; parallax mas; lens_x/lens_y pixels from each frame's "
                      "central pixel; reg_x/reg_y pixels (frames 2.. relative to frame 1); counts photons per pixel"}
    attrs.update(extra_attrs or {})
    for name in idata.groups():
        idata[name].attrs.update(attrs)
    return idata
