"""From a NUTS run to an ArviZ ``InferenceData``: groups, posterior predictive, NetCDF.

Groups written:

* ``posterior``: every sampled and derived site -- ``theta_e`` [arcsec], ``mass``
  [Msun], ``distance`` [pc], ``parallax`` [mas], ``lens_x``/``lens_y`` [pixels from the
  central pixel], ``sky`` [counts/pixel], ``coef`` (dim ``shapelet``, with coordinates ``n1``, ``n2``; full model only),
  ``lens_flux`` [photons] with lens light (the collapsed model: one draw per posterior draw from
  its exact Gaussian conditional, see :func:`collapsed_lens_flux`);
* ``sample_stats``: ``diverging``, ``energy``, ``lp``, ``n_steps``, ``tree_depth``,
  ``acceptance_rate``, ``step_size``;
* ``observed_data``: ``counts`` (raw counts, dims ``y``, ``x``);
* ``constant_data``: ``variance`` and ``mask`` used by the model;
* ``posterior_predictive``: ``counts`` (replicated images) and ``model_image`` (noise-free
  lensed galaxy) for an evenly thinned subset of draws (``ppc_draws`` in all); for the
  collapsed model the coefficients are drawn from their exact Gaussian conditional
  posterior given each draw's theta_E, lens position and sky;
* attributes: the model specification, the sampler settings, gradient counts, wall times
  and the nsmass version, as JSON strings (``nsmass_spec``, ``nsmass_sampler``, ...).
"""

import json
import os

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer import Predictive

from .. import __version__
from ..errors import InputError
from ..model.bayes import RATE_FLOOR, lens_model
from ..model.core.poisson import poisson
from ..model.design import telescope_design
from ..observation.io import atomic_file
from .marginal import gaussian_amplitudes, normal_equations

__all__ = ["tree_depth", "to_inference_data", "save_netcdf", "load_netcdf", "posterior_predictive", "conditional_coefficients",
           "collapsed_lens_flux"]

_STATS = {"diverging": "diverging", "energy": "energy", "num_steps": "n_steps", "accept_prob": "acceptance_rate",
          "adapt_state.step_size": "step_size"}


def tree_depth(num_steps):
    """NUTS tree depth from numpyro's leapfrog count: a full tree of depth d takes
    2^d - 1 steps (an early U-turn fewer), so depth = floor(log2(steps)) + 1 and a
    saturated tree has depth == max_tree_depth."""
    return np.floor(np.log2(np.maximum(np.asarray(num_steps), 1))).astype(int) + 1


def _thin_index(n_draws, per_chain):
    per_chain = max(1, min(int(per_chain), n_draws))
    return np.unique(np.linspace(0, n_draws - 1, per_chain).round().astype(int))


def conditional_coefficients(L, d, w, prior_precision, key):
    """One draw from the Gaussian posterior of the coefficients given the design ``L``:
    mean ``C P``, covariance ``C = (L^T W L + Lambda)^-1`` (Jacobi-scaled Cholesky)."""
    return gaussian_amplitudes(*normal_equations(L, d, w), prior_precision, key)[1]


def posterior_predictive(result, ppc_draws=200, seed=1):
    """``{"counts", "model_image"}`` arrays ``(chain, draw, ny, nx)`` and the draw index."""
    samples = result.samples()
    chains, n_draws = next(iter(samples.values())).shape[:2]
    idx = _thin_index(n_draws, np.ceil(ppc_draws / chains))
    spec = result.spec
    key = jax.random.PRNGKey(seed)
    flat = {k: v[:, idx].reshape((-1,) + v.shape[2:]) for k, v in samples.items()}
    if result.model == "full":
        pred = Predictive(lens_model, posterior_samples=flat, return_sites=["counts", "model_image"])
        out = pred(key, spec=spec.replace(keep_image=True), data=None)
        out = {k: np.asarray(v) for k, v in out.items()}
    else:
        out = _collapsed_predictive(result, flat, key)
    out = {k: v.reshape((chains, idx.size) + v.shape[1:]) for k, v in out.items()}
    return out, idx


def _collapsed_predictive(result, flat, key):
    spec, lk = result.spec, result.likelihood
    g = spec.grid
    counts = jnp.asarray(result.counts.ravel())
    w = jnp.asarray(_weights(spec, lk.variance).ravel())
    prior = lk.prior
    ps = g.pixscale
    n = flat["theta_e"].shape[0]
    sky = flat["sky"] if "sky" in flat else np.full(n, float(spec.sky))
    args = (jnp.asarray(flat["theta_e"]), jnp.asarray(flat["lens_x"]) * ps, jnp.asarray(flat["lens_y"]) * ps,
            jnp.asarray(sky), jax.random.split(key, n))

    def one(a):
        theta, zx, zy, s, k = a
        L = telescope_design(g, spec.basis, zx, zy, theta, spec.instrument, spec.lens_light)
        k1, k2 = jax.random.split(k)
        coef = conditional_coefficients(L, counts - s, w, prior, k1)
        mu = L @ coef
        if spec.likelihood == "poisson":
            rep = poisson(k2, jnp.maximum(mu + s, RATE_FLOOR))
        else:
            rep = mu + s + jnp.sqrt(1.0 / jnp.where(w > 0, w, 1.0)) * jax.random.normal(k2, mu.shape, mu.dtype)
        return rep.reshape(g.shape), mu.reshape(g.shape)

    rep, mu = jax.lax.map(jax.jit(one), args)
    return {"counts": np.asarray(rep), "model_image": np.asarray(mu)}


def collapsed_lens_flux(result, samples, seed=1):
    """The lens's flux [photons] for every draw of the collapsed model, ``(chain, draw)``:
    one exact draw from its Gaussian conditional posterior given the draw's theta_E, lens
    position and sky (the coefficients marginalised), so the set is a sample of its
    marginal posterior, as the full model's ``lens_flux`` site is."""
    spec, lk = result.spec, result.likelihood
    shape = samples["theta_e"].shape
    n = int(np.prod(shape))
    ps = spec.grid.pixscale
    sky = samples["sky"].ravel() if "sky" in samples else np.full(n, float(spec.sky))
    _, draw = lk.amplitude_draws(samples["theta_e"].ravel(), samples["lens_x"].ravel() * ps,
                                 samples["lens_y"].ravel() * ps, sky,
                                 jax.random.fold_in(jax.random.PRNGKey(seed), 1))
    return np.asarray(draw[:, -1]).reshape(shape)


def _weights(spec, variance):
    v = np.asarray(variance, float)
    w = 1.0 / np.where(v > 0, v, 1.0)
    if spec.mask is not None:
        w = np.where(np.asarray(spec.mask, bool), 0.0, w)
    return w


def to_inference_data(result, ppc_draws=200, seed=1, extra_attrs=None):
    """ArviZ InferenceData of a :class:`~nsmass.inference.nuts.SampleResult`."""
    spec = result.spec
    post = result.samples()
    post.pop("model_image", None)
    if result.model == "collapsed" and spec.lens_light is not None:
        post["lens_flux"] = collapsed_lens_flux(result, post, seed)
    ef = result.extra_fields()
    stats = {new: ef[old] for old, new in _STATS.items() if old in ef}
    if "potential_energy" in ef:
        stats["lp"] = -ef["potential_energy"]
    if "num_steps" in ef:
        stats["tree_depth"] = tree_depth(ef["num_steps"])
    if result.likelihood is not None:
        variance = result.likelihood.variance
    elif spec.variance is not None:
        variance = np.asarray(spec.variance, float)
    else:  # Poisson: the data's own estimate, for residual maps
        variance = np.maximum(result.counts, 1.0)
    mask = np.zeros(spec.grid.shape, bool) if spec.mask is None else np.asarray(spec.mask, bool)
    dims = {"coef": ["shapelet"], "counts": ["y", "x"], "model_image": ["y", "x"], "variance": ["y", "x"],
            "mask": ["y", "x"]}
    coords = {"shapelet": np.arange(spec.basis.size), "y": np.arange(spec.grid.ny), "x": np.arange(spec.grid.nx)}
    groups = dict(posterior=post, sample_stats=stats, observed_data={"counts": result.counts},
                  constant_data={"variance": variance, "mask": mask.astype(np.int8)})
    if ppc_draws:
        ppc, idx = posterior_predictive(result, ppc_draws, seed)
        groups["posterior_predictive"] = ppc
    idata = az.from_dict(**groups, coords=coords, dims=dims)
    if ppc_draws:
        idata.posterior_predictive = idata.posterior_predictive.assign_coords(draw=idx)
    if "coef" in idata.posterior:
        n1, n2 = spec.basis.indices
        idata.posterior = idata.posterior.assign_coords(n1=("shapelet", n1), n2=("shapelet", n2))
    attrs = {
        "nsmass_version": __version__,
        "nsmass_model": result.model,
        "nsmass_spec": json.dumps(spec.to_dict()),
        "nsmass_sampler": json.dumps(result.config.to_dict()),
        "nsmass_grad_evals_warmup": json.dumps(np.asarray(result.grad_evals_warmup).tolist()),
        "nsmass_grad_evals_sampling": json.dumps(np.asarray(result.grad_evals_sampling).tolist()),
        "nsmass_wall_s": json.dumps(result.wall_s),
        "nsmass_map": json.dumps({k: np.asarray(v).tolist() for k, v in result.map_values.items()
                                  if k not in ("coef", "model_image")}),
        "nsmass_notes": json.dumps(result.notes),
        "units": "theta_e arcsec; mass Msun; distance pc; parallax mas; lens_flux photons; lens_x/lens_y pixels "
                 "from the central pixel (x = FITS axis 1); sky and counts photons per pixel; coef count arcsec",
    }
    attrs.update(extra_attrs or {})
    for name in idata.groups():
        idata[name].attrs.update(attrs)
    return idata


def save_netcdf(idata, path):
    """Write atomically (:func:`~nsmass.observation.io.atomic_file`)."""
    with atomic_file(path) as tmp:
        idata.to_netcdf(tmp, engine="h5netcdf")
    return path


def load_netcdf(path):
    if not os.path.exists(path):
        raise InputError(f"no such posterior file: {path}")
    if os.path.isdir(path):
        raise InputError(f"{path} is a directory, not a posterior file")
    try:
        idata = az.from_netcdf(path, engine="h5netcdf")
        for g in idata.groups():  # every array read now: a corrupt chunk fails here, not at a later lazy read
            getattr(idata, g).load()
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path} is not a readable NetCDF/HDF5 posterior ({exc})") from exc
    if "posterior" not in idata.groups() or "theta_e" not in idata.posterior.data_vars:
        raise InputError(f"{path} is a NetCDF file but not an nsmass posterior (no posterior group with theta_e): "
                         "give a file written by nsmass sample")
    for dim in ("chain", "draw"):
        if dim not in idata.posterior.sizes:
            raise InputError(f"{path}: the posterior has no '{dim}' dimension")
    return idata
