"""NUTS for the full and the collapsed lens model, preconditioned at the MAP.

Preconditioning (``mass_matrix="laplace"``, the default): the posterior of the full
model is, to a very good approximation, Gaussian in the unconstrained space -- the
coefficients enter linearly and the Poisson counts are large -- but the 484 shapelet
coefficients are strongly correlated with each other and with theta_E.  We find the MAP
by damped Newton on the potential (started from the analytic solution: theta_E from the
marginal likelihood, coefficients from the linear solve), take the exact Hessian there,
and hand NUTS its inverse as a fixed dense inverse mass matrix.  That is the same as
whitening every parameter with the Cholesky factor of the Laplace posterior; only the
step size is adapted during warmup.  ``"diagonal"`` is numpyro's default (diagonal mass
matrix adapted in warmup), kept for the benchmark; ``"dense"`` adapts a dense matrix.

Chains start at the MAP (a lens on a pixel centre is refused by the priors and nudged
off if the MAP lands within 1e-3 pixel of one).  Every chain's divergences, tree depth
and gradient count are recorded; :func:`nsmass.inference.diagnostics.summarize` turns them
into warnings.
"""

import time
import warnings
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from numpyro.infer import MCMC, NUTS

from ..errors import IllConditionedError, InputError
from ..memory import memory_budget, require_memory
from ..model.bayes import HYPER_SITES, initial_coefficients, lens_model
from ..model.priors import theta_e_from_mass_jax
from ..observation.exposure import ImageData
from .collapsed import CollapsedLikelihood, collapsed_lens_model, strength_range
from .fit import LensLikelihood, likelihood_bytes

__all__ = ["SamplerConfig", "SampleResult", "sample_posterior", "find_map", "initial_values", "sampler_bytes", "MODELS",
           "MASS_MATRICES"]

MODELS = ("full", "collapsed")
CHAIN_METHODS = ("sequential", "vectorized", "parallel")
MASS_MATRICES = ("laplace", "diagonal", "dense")
THETA_CAP_SIGMAS = 12.0  # collapsed fast path: built up to best fit + 12 sigma
EXTRA_FIELDS = ("num_steps", "diverging", "energy", "accept_prob", "potential_energy", "adapt_state.step_size")


@dataclass(frozen=True)
class SamplerConfig:
    chains: int = 4
    warmup: int = 1000
    samples: int = 1000
    seed: int = 0
    target_accept: float = 0.8
    max_tree_depth: int = 10
    mass_matrix: str = "laplace"
    progress: bool = True
    # "sequential": chains one after another; "vectorized": all chains in one vmapped program
    # (one device: a GPU's route); "parallel": one chain per device (on CPU, host devices
    # made by nsmass.inference.nuts.set_host_devices before JAX starts)
    chain_method: str = "sequential"

    def __post_init__(self):
        if self.chain_method not in CHAIN_METHODS:
            raise InputError(f"chain method must be one of {CHAIN_METHODS}, got {self.chain_method!r}")
        for name in ("chains", "warmup", "samples"):
            v = getattr(self, name)
            if int(v) != v or v < (1 if name != "warmup" else 0):
                raise InputError(f"{name} must be a positive integer, got {v!r}")
        if not 0 < self.target_accept < 1:
            raise InputError(f"target acceptance must be in (0, 1), got {self.target_accept}")
        if self.mass_matrix not in MASS_MATRICES:
            raise InputError(f"mass matrix must be one of {MASS_MATRICES}, got {self.mass_matrix!r}")

    def to_dict(self):
        return dict(self.__dict__)


@dataclass
class SampleResult:
    mcmc: MCMC
    model: str
    spec: object
    counts: np.ndarray
    config: SamplerConfig
    map_values: dict
    laplace_cov: np.ndarray  # unconstrained-space covariance at the MAP (None for "diagonal")
    site_order: list
    grad_evals_warmup: np.ndarray  # per chain
    grad_evals_sampling: np.ndarray  # per chain
    wall_s: dict = field(default_factory=dict)
    likelihood: object = None  # CollapsedLikelihood for the collapsed model
    notes: list = field(default_factory=list)

    def samples(self, group_by_chain=True):
        return {k: np.asarray(v) for k, v in self.mcmc.get_samples(group_by_chain=group_by_chain).items()}

    def extra_fields(self):
        return {k: np.asarray(v) for k, v in self.mcmc.get_extra_fields(group_by_chain=True).items()}


def sampler_bytes(spec, model, mass_matrix="laplace"):
    """Peak bytes of :func:`sample_posterior`.

    Full model (D = K + a few parameters): the MAP Hessian by forward-over-reverse
    autodiff holds D tangents of the image's intermediates, ``2 D (n+1) N_pix``, plus ~6
    dense ``D x D`` matrices (Hessian, its factor, the Laplace covariance, NUTS's mass
    matrix and its factor); through an instrument each tangent also carries the K columns'
    passes through it (``D K`` column buffers: the 41 x 41, 190-shapelet, 1-mas-PSF case of
    issue 44 ran out of memory at 37.7 GB).  ``mass_matrix`` other than ``laplace``: no Hessian
    (:func:`find_map` by L-BFGS-B), the gradient's one tangent.  Collapsed model: the likelihood
    build plus ~4 ``K x K`` matrices per forward-mode tangent (one per non-linear parameter and
    the value)."""
    g, b = spec.grid, spec.basis
    n_nonlin = 4 + (0 if spec.lens.fixed else 2)
    t_hi = spec.strength.hi if spec.strength.param == "theta_e" else 0.05
    lk = likelihood_bytes(g, b, "fast", min(t_hi, 0.05))
    if model == "full":
        D = b.size + n_nonlin + (spec.lens_light is not None)
        T = D if mass_matrix == "laplace" else 1  # the tangents held at once (the Hessian's, or the gradient's)
        inst = spec.instrument
        if inst is None:
            return lk + 8 * (6 * D * D + 2 * T * (b.n_max + 1) * g.npix)
        # through the instrument: the tangents live on the padded sub-pixel grid and its FFTs
        return 2 * lk + 8 * (6 * D * D + 2 * T * (b.n_max + 1) * inst.n_sub) + T * b.size * inst.bytes_per_column()
    dense = 0 if spec.lens.fixed else likelihood_bytes(g, b, "direct")
    return lk + dense + 8 * 4 * b.size * b.size * (n_nonlin + 1)


def _model_and_kwargs(spec, counts, model, variance=None, fit=None):
    if model == "full":
        return lens_model, {"spec": spec.replace(keep_image=False), "data": jnp.asarray(counts)}, None
    from .collapsed import free_lens_fast

    theta_max = None
    # the cap (best fit + 12 sigma of the fixed-lens fit) only bounds the fast paths' cost;
    # a free lens can widen theta_E's posterior, so its series gets twice that headroom (and
    # the draws are checked against the cap below); the dense path has no range limit
    if fit is not None and np.isfinite(fit.sigma_laplace):
        width = THETA_CAP_SIGMAS * max(fit.sigma_laplace, fit.err_plus)
        if spec.lens.fixed:
            theta_max = fit.theta_e + width
        elif free_lens_fast(spec):
            theta_max = fit.theta_e + 2.0 * width
    lk = CollapsedLikelihood(spec, counts, variance, theta_max=theta_max)
    return collapsed_lens_model, {"spec": spec, "likelihood": lk}, lk


def strength_values(spec, theta):
    """Starting values of the strength and distance sites for a theta_E [arcsec]."""
    st = spec.strength
    values = {}
    if st.param == "theta_e":
        values["theta_e"] = theta
    if spec.distance is not None:
        dp = spec.distance
        if dp.kind == "parallax":
            values["parallax"] = float(dp.value)
        else:
            values["distance"] = float(dp.value)
        if st.param == "mass":
            d = dp.median_pc
            m = (theta / float(theta_e_from_mass_jax(1.0, d, spec.source_distance_pc))) ** 2
            values["mass"] = float(np.clip(m, st.lo * 1.01 + 1e-12, st.hi * 0.99))
    return values


def initial_values(spec, counts, variance=None, model="full"):
    """Analytic starting point: theta_E maximising the marginal likelihood at the prior
    lens position and sky, and (full model) the coefficients' linear solution there."""
    counts = np.asarray(counts, float)
    sky = float(spec.sky) if spec.sky_known else float(spec.sky.mean)
    var = np.maximum(counts, 1.0) if variance is None else variance
    data = ImageData(counts - sky, var, spec.grid.pixscale, spec.mask)
    st = spec.strength
    t_hi = st.hi if st.param == "theta_e" else 0.05
    lk = LensLikelihood(data, spec.basis, (spec.lens.x, spec.lens.y) if spec.lens.fixed else _off_centre(spec),
                        prior_sigma=spec.coef_sigma, theta_e_max=t_hi, instrument=spec.instrument,
                        lens_light=spec.lens_light)
    lo = max(st.lo, 1e-3 * t_hi) if st.param == "theta_e" else 1e-3 * t_hi
    fit = lk.best_fit(lo, t_hi * 0.999)
    theta = float(np.clip(fit.theta_e, lo * 1.01 + 1e-12, t_hi * 0.99))
    values = strength_values(spec, theta)
    if not spec.lens.fixed:
        values["lens_x"], values["lens_y"] = _off_centre(spec)
    if not spec.sky_known:
        values["sky"] = sky
    if model == "full":
        a = np.asarray(lk.evaluate(theta).coef)
        values.update(initial_coefficients(spec, a[:spec.basis.size]))
        if spec.lens_light is not None:
            values["lens_flux"] = float(a[-1])
    return values, fit


def _off_centre(spec, tol=1e-3):
    x, y = float(spec.lens.x), float(spec.lens.y)
    if spec.grid.distance_to_nearest_centre(x, y) < tol:
        x += 0.5  # half a pixel off: never start a chain on the singular point
    return x, y


def _compiled_model(model_fn, model_kwargs):
    """Jitted potential (unconstrained dict -> energy), its unconstrain and constrain maps.

    numpyro's ``initialize_model`` traces the model op by op outside jit -- on this machine
    some 200-250 small XLA compilations (~8 s) per model and shape, paid once by the MAP and
    again by NUTS's own initialisation.  These three compiled programs replace it; NUTS
    then samples the potential directly and ``postprocess_fn`` maps its draws back."""
    from numpyro.infer.util import constrain_fn, potential_energy, unconstrain_fn

    pot = jax.jit(lambda z: potential_energy(model_fn, (), model_kwargs, z))
    unconstrain = jax.jit(lambda v: unconstrain_fn(model_fn, (), model_kwargs, v))
    constrain = jax.jit(lambda z: constrain_fn(model_fn, (), model_kwargs, z, return_deterministic=True))
    return pot, unconstrain, constrain


HELD_SD = 0.5  # a held site's width in the mass matrix [unconstrained units]: adaptation refines it


def find_map(model_fn, model_kwargs, init, *, max_iter=30, hold=(), hessian=True):
    """Damped-Newton MAP in numpyro's unconstrained space.

    Returns ``(z_map dict, hessian (D, D), site_order, potential_fn, constrain_fn)``;
    raises :class:`~nsmass.errors.IllConditionedError` if the Hessian is not positive
    definite at the end.  The potential, its gradient and Hessian are compiled once; the
    Newton arithmetic is numpy (no per-operation compilation).  ``hold``: sites kept at
    their ``init`` values (the source prior's hyperparameters, whose joint mode with the
    coefficients is a funnel's neck, not a posterior summary); their rows and columns of
    the Hessian are replaced by ``1 / HELD_SD^2`` on the diagonal.  ``hessian=False``: no
    Hessian at all (a diagonal or adapted mass matrix needs none, and through a PSF the dense
    autodiff Hessian is the largest allocation of a run): the MAP by L-BFGS-B on the gradient,
    ``hessian`` returned None.
    """
    from scipy.linalg import cho_solve

    pot, unconstrain, constrain = _compiled_model(model_fn, model_kwargs)
    z0 = unconstrain({k: jnp.asarray(v) for k, v in init.items()})
    q0, unravel = ravel_pytree(z0)
    held = np.asarray(ravel_pytree({k: jnp.full(jnp.shape(v), k in hold, float) for k, v in z0.items()})[0]) > 0.5
    free = ~held

    def u(q):
        return pot(unravel(q))

    # two programs, not three: the line search uses the value-and-gradient program too,
    # and its accepted point's gradient is the next step's (no separate value program)
    vg = jax.jit(jax.value_and_grad(u))
    hess = jax.jit(jax.hessian(u)) if hessian else None

    def value_grad(q):
        f, g = vg(jnp.asarray(q))
        return float(f), np.where(free, np.asarray(g), 0.0)

    def full_hessian(q):
        H = np.asarray(hess(jnp.asarray(q)))
        H = np.where(free[:, None] & free[None, :], H, 0.0)
        return H + np.diag(np.where(held, 1.0 / HELD_SD**2, 0.0))

    def factor(q):
        H = full_hessian(q)
        try:
            return np.linalg.cholesky(0.5 * (H + H.T))
        except np.linalg.LinAlgError:
            return None

    q = np.asarray(q0)
    f, g = value_grad(q)
    if not np.isfinite(f):
        raise InputError("the starting point has zero posterior density: check the priors against the data")
    if not hessian:
        from scipy.optimize import minimize

        def fg(x):
            f, g = value_grad(np.where(free, x, q0))
            return (f, g) if np.isfinite(f) else (np.inf, np.zeros_like(g))

        r = minimize(fg, q, jac=True, method="L-BFGS-B", options={"maxiter": 50 * max_iter, "gtol": 1e-6})
        if not np.isfinite(r.fun):
            raise IllConditionedError("the MAP search left the posterior's support: check the priors against the data")
        return unravel(jnp.asarray(np.where(free, r.x, q0))), None, sorted(z0), pot, constrain
    # Chord Newton: the posterior is close to Gaussian, so one Hessian factor serves
    # several steps; it is refreshed after a damped step and checked at the end.
    c = factor(q)
    for it in range(max_iter):
        if c is not None:
            step = -cho_solve((c, True), g)
        else:  # not convex here: a short gradient step
            step = -g / (np.linalg.norm(g) + 1e-30) * 1e-2
        decrement = float(-g @ step)
        if c is not None and decrement < 1e-6:  # within ~1e-3 sd of the optimum
            break
        t = 1.0
        for _ in range(30):
            f_new, g_new = value_grad(q + t * step)
            if np.isfinite(f_new) and f_new <= f - 1e-4 * t * max(decrement, 0.0):
                break
            t *= 0.5
        else:
            break
        q, f, g = q + t * step, f_new, g_new
        if c is None or t < 0.5:
            c = factor(q)
    H = full_hessian(q)
    H = 0.5 * (H + H.T)
    evals = np.linalg.eigvalsh(H)
    if not (np.all(np.isfinite(evals)) and evals.min() > 0):
        raise IllConditionedError(
            f"the posterior Hessian at the MAP is not positive definite (smallest eigenvalue {evals.min():.3g}): "
            "a parameter is unconstrained by data and prior")
    order = sorted(z0)
    return unravel(jnp.asarray(q)), H, order, pot, constrain


def run_nuts(pot, constrain, z_map, H, config, forward=False, adapt=False):
    """NUTS on a compiled potential from the MAP ``z_map`` (Laplace mass matrix ``H^-1`` by
    default; ``adapt``: as the start of a dense adaptation, for posteriors the Laplace
    approximation misses, e.g. with sampled source hyperparameters); ``forward``:
    forward-mode gradients (few parameters, a Cholesky inside).  Returns ``(cov, mcmc,
    n_warmup_steps, split_time, t_start, t_end)``."""
    cov = None
    common = dict(potential_fn=pot, target_accept_prob=config.target_accept, max_tree_depth=config.max_tree_depth,
                  forward_mode_differentiation=forward)
    if config.mass_matrix == "laplace":
        cov = np.linalg.inv(H)
        cov = 0.5 * (cov + cov.T)
        kernel = NUTS(dense_mass=True, inverse_mass_matrix=jnp.asarray(cov), adapt_mass_matrix=bool(adapt), **common)
    else:
        kernel = NUTS(dense_mass=config.mass_matrix == "dense", **common)
    # NUTS samples the compiled potential; postprocess_fn maps its draws to the model's sites
    method = config.chain_method
    if method == "parallel" and jax.local_device_count() < config.chains:
        warnings.warn(f"parallel chains need {config.chains} devices, JAX has {jax.local_device_count()}: the chains "
                      "run one after another (on CPU start a fresh process with --chain-method parallel, or call "
                      "nsmass.inference.nuts.set_host_devices before JAX starts)", stacklevel=2)
        method = "sequential"
    progress = config.progress and method == "sequential"
    if method == "sequential" and config.chains > 1 and not progress:
        method = _chains_in_one_program
    mcmc = MCMC(kernel, num_warmup=config.warmup, num_samples=config.samples, num_chains=config.chains,
                chain_method=method, progress_bar=progress, postprocess_fn=constrain)
    key = jax.random.PRNGKey(config.seed)
    n = config.chains
    start = z_map if n == 1 else jax.tree.map(lambda v: jnp.broadcast_to(v, (n,) + jnp.shape(v)), z_map)
    t1 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="There are not enough devices")
        n_warm, split = _run_chains(mcmc, key, start, config)
    return cov, mcmc, n_warm, split, t1, time.perf_counter()


def _chains_in_one_program(chain):
    """Sequential chains as one compiled ``lax.map`` over the chains.

    numpyro's sequential route runs each chain's loop from Python and wraps the loop body
    in a new jitted function per chain, so every chain compiles the whole NUTS loop again
    (~2 s a chain on CPU for a small problem: more than it samples).  Mapped inside one
    program the chains still run one after another, with the same per-chain keys and
    starting states, and the loop compiles once.  Without a progress bar only: numpyro
    shows none for a mapped chain method."""
    return jax.jit(lambda args: jax.lax.map(chain, args))


def set_host_devices(n):
    """Make ``n`` CPU devices for parallel chains; only effective before JAX has started
    (its first computation).  Returns the number of devices JAX then has."""
    import os

    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        os.environ["XLA_FLAGS"] = (flags + f" --xla_force_host_platform_device_count={int(n)}").strip()
    return jax.local_device_count()


def check_counts(spec, counts, model, what="the image", mass_matrix="laplace"):
    """The raw counts of one frame, checked against its spec and model (memory included);
    rounded to integers for the Poisson likelihood."""
    counts = np.asarray(counts, float)
    if counts.shape != spec.grid.shape:
        raise InputError(f"counts shape {counts.shape} of {what} does not match the grid {spec.grid.shape}")
    need, budget = sampler_bytes(spec, model, mass_matrix), memory_budget()
    if model == "full" and mass_matrix == "laplace" and sampler_bytes(spec, model, "diagonal") <= budget < need:
        require_memory(need, f"the Laplace mass matrix (the MAP's dense Hessian of {spec.basis.size} shapelets through "
                       "the telescope)", "use --mass-matrix diagonal, which takes no Hessian", budget)
    require_memory(need, f"the {model} model with {spec.basis.size} shapelets on {spec.grid.npix} pixels",
                   "lower n_max or fit a smaller field", budget)
    good = np.ones(counts.shape, bool) if spec.mask is None else ~np.asarray(spec.mask, bool)
    if not np.all(np.isfinite(counts[good])):
        raise InputError(f"{what} has non-finite unmasked pixels: mask them")
    if model == "full" and spec.likelihood == "poisson":
        if np.any(counts[good] < 0) or np.max(np.abs(counts[good] - np.round(counts[good]))) > 1e-6:
            raise InputError(
                "the Poisson likelihood needs raw photon counts (image + sky >= 0, integer): give the sky that was "
                "subtracted (--sky / SKYPIX), or use --likelihood gaussian / --model collapsed for calibrated images")
        counts = np.where(good, np.round(counts), 0.0)
    return counts


def sample_posterior(spec, counts, *, model="full", config=SamplerConfig(), variance=None):
    """Run NUTS.  ``counts``: raw counts (image + sky), ``(ny, nx)``."""
    if model not in MODELS:
        raise InputError(f"model must be one of {MODELS}, got {model!r}")
    counts = check_counts(spec, counts, model, mass_matrix=config.mass_matrix)
    wall = {}
    t0 = time.perf_counter()
    init, fit = initial_values(spec, counts, variance, model)
    model_fn, kwargs, lk = _model_and_kwargs(spec, counts, model, variance, fit)
    hyper = model == "full" and spec.coef_hyperprior is not None
    z_map, H, order, pot, constrain = find_map(model_fn, kwargs, init, hold=HYPER_SITES if hyper else (),
                                               hessian=config.mass_matrix == "laplace")
    map_values = {k: np.asarray(v) for k, v in constrain(z_map).items()}
    notes = []
    if hyper and config.mass_matrix == "laplace":
        notes.append("source hyperparameters sampled: the MAP holds them at the evidence's values and the Laplace "
                     "mass matrix is adapted during warmup")
    if "lens_x" in map_values and not spec.lens.fixed:
        if spec.grid.distance_to_nearest_centre(float(map_values["lens_x"]), float(map_values["lens_y"])) < 1e-3:
            notes.append("the MAP lens position is within 1e-3 pixel of a pixel centre")
    wall["map_s"] = time.perf_counter() - t0
    cov, mcmc, n_warm, split, t1, t3 = run_nuts(pot, constrain, z_map, H, config, forward=model == "collapsed",
                                                adapt=hyper)
    # compilation included; one loop runs both phases, so they are timed together
    wall.update({"warmup_s": split - t1, "sampling_s": t3 - split} if split else {"chains_s": t3 - t1})
    if lk is not None and lk.theta_max < strength_range(spec):
        th = np.asarray(mcmc.get_samples()["theta_e"])
        if np.mean(th > lk.theta_max - 0.25 * (lk.theta_max - fit.theta_e)) > 0.001:
            notes.append(f"collapsed model: draws reach the theta_E cap {lk.theta_max:.5g}\" of its fast path "
                         "(best fit + 12 sigma): the analytic fit and the posterior disagree; rerun with --model full")
    n_samp = np.asarray(mcmc.get_extra_fields(group_by_chain=True)["num_steps"]).reshape(config.chains, -1).sum(1)
    return SampleResult(mcmc, model, spec, counts, config, map_values, cov, order, n_warm, n_samp, wall, lk, notes)


def _run_chains(mcmc, key, start, config):
    """Warmup and sampling of every chain in one compiled loop.

    numpyro's ``warmup()`` then ``run()`` compiles (and, chain after chain, traces) two
    loops of the same kernel -- the warmup's and the sampling's -- which on CPU costs more
    than sampling a small problem.  Here one ``run()`` collects the warmup draws too (the
    kernel adapts while ``i < num_warmup`` either way, so the chain is the same); they are
    counted (gradient evaluations) and dropped.  Uses numpyro's collection window
    (``MCMC._set_collection_params``, numpyro 0.22 as pinned); without it the two-phase
    route is taken.  Returns the warmup gradient count per chain and the time the warmup
    ended where the phases ran apart (else None)."""
    W, S, n = config.warmup, config.samples, config.chains
    if W == 0:
        if mcmc.chain_method == "sequential":
            _compiled_init(mcmc, key, start, config)
        t = time.perf_counter()
        mcmc.run(key, init_params=start, extra_fields=EXTRA_FIELDS)
        return np.zeros(n), t
    if not hasattr(mcmc, "_set_collection_params"):  # another numpyro: warmup, then sampling
        mcmc.warmup(key, init_params=start, extra_fields=("num_steps",), collect_warmup=True)
        n_warm = np.asarray(mcmc.get_extra_fields(group_by_chain=True)["num_steps"]).reshape(n, -1).sum(1)
        t2 = time.perf_counter()
        mcmc.run(mcmc.post_warmup_state.rng_key, extra_fields=EXTRA_FIELDS)
        return n_warm, t2
    if mcmc.chain_method == "sequential":
        _compiled_init(mcmc, key, start, config)
    mcmc._set_collection_params(0, W + S, W + S, None)
    mcmc.run(key, init_params=start, extra_fields=EXTRA_FIELDS)
    states = mcmc._states  # (chains, W + S, ...)
    n_warm = np.asarray(states["num_steps"])[:, :W].reshape(n, -1).sum(1)
    # numpy slices: jnp ones compile a small program per site and shape (~30 per sample call)
    mcmc._states = jax.tree.map(lambda v: np.asarray(v)[:, W:], states)
    mcmc._states_flat = None
    return n_warm, None


def _compiled_init(mcmc, key, start, config):
    """Initialise every chain in one compiled, vmapped call.

    numpyro initialises each sequential chain outside jit: the heuristic step-size search
    and the adapter's set-up run op by op (~300 dispatches per chain, and the potential's
    gradient compiled once more for them).  Here the same ``kernel.init`` (same per-chain
    keys as ``MCMC.run`` splits) runs under ``jit(vmap)``, and the states are handed to
    ``run()`` through its init-state cache (numpyro 0.22 as pinned; without that cache
    numpyro initialises as usual)."""
    try:
        from numpyro.infer.mcmc import _hashable
    except ImportError:
        return
    if not isinstance(getattr(mcmc, "_init_state_cache", None), dict):
        return
    kernel, W, n = mcmc.sampler, config.warmup, config.chains

    def one(k, z):
        return kernel.init(k, W, z, (), {})

    state = jax.jit(one)(key, start) if n == 1 else jax.jit(jax.vmap(one))(jax.random.split(key, n), start)
    mcmc._init_state_cache[(_hashable(key),)] = state
