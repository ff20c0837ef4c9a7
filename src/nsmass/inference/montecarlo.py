"""Monte-Carlo error campaigns: N noise realisations of one configuration -> best-fit
theta_E for each -> median and 16/84-percentile errors.

* Seeded per realisation: realisation ``i`` uses ``fold_in(PRNGKey(seed), i)``, so the
  numbers do not depend on the batch size or on where a run was interrupted.
* Batched: a batch of realisations is simulated and fitted inside one compiled call.
* Checkpointed: after every batch the finished realisations go to an ``.npz`` written
  atomically; a rerun with the same checkpoint resumes without losing or repeating a
  realisation (a checkpoint of a different configuration is refused).
* Fixed variance maps (``variance="model"``) reuse the far-field normal-matrix series for
  every realisation; the paper's data-dependent variance (``"data"``) rebuilds it.
"""

import hashlib
import json
import zipfile
from collections import OrderedDict, namedtuple
from dataclasses import asdict, dataclass, field
from functools import wraps
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from .. import __version__
from ..errors import InputError
from ..memory import require_memory
from ..model.core.poisson import poisson
from ..model.design import design_bytes, lensed_design
from ..model.shapelets import ShapeletBasis
from ..model.simulate import SimulationConfig, mean_counts
from .expansion import (
    assemble_terms,
    expansion_marginal,
    fixed_weight_neg2lnl,
    fixed_weight_tables,
    near_pixels,
    near_radius,
    normal_series,
    projection_series,
)
from .fit import DEFAULT_EPS, DEFAULT_ORDER, likelihood_bytes, near_count, prior_precision, validate_lens
from .marginal import check_conditioning, marginal_likelihood
from .optimize import OPTIMISER_CONSTANTS, minimise_parabolic

__all__ = ["CampaignSpec", "CampaignResult", "run_campaign", "campaign_realisations", "campaign_task", "summarise", "campaign_bytes", "ZeroCountError",
           "checkpoint_count"]


class ZeroCountError(InputError):
    """sigma^2 = raw counts is zero on a zero-count pixel: an infinite weight."""


# objective(chi2_part, logdet) where chi2_part = d'Wd - P'CP
OBJECTIVES = {
    "marginal": lambda c, ld: c + ld,
    "profile": lambda c, ld: c,
    "printed_sign": lambda c, ld: c - ld,
}


@dataclass(frozen=True)
class CampaignSpec:
    """One Monte-Carlo configuration.  ``bracket``: theta_E search range (arcsec)."""

    sim: SimulationConfig = field(default_factory=SimulationConfig)
    basis: ShapeletBasis = field(default_factory=lambda: ShapeletBasis(0.03, 21))
    bracket: tuple = (0.0005, 0.02)
    variance: str = "data"  # "data": sigma^2 = raw counts (paper); "model": mu + sky
    method: str = "fast"
    order: int = DEFAULT_ORDER
    eps_max: float = DEFAULT_EPS
    n_grid: int = 7  # coarse grid of the parabolic minimiser
    n_iter: int = 4  # successive parabolic steps
    grid_points: int = 96  # theta_E grid of the fixed-variance tables
    # what is minimised: "marginal" = -2 ln L (chi2 + ln det C^-1, the consistent
    # marginal likelihood); "profile" = residual chi2 only (coefficients maximised, no
    # Occam term); "printed_sign" = chi2 - ln det C^-1 (the sign of the paper's printed
    # eq. 6).  The last two exist to test readings of the paper, not for science.
    objective: str = "marginal"
    # where realisations are drawn: "model" = Poisson(noise-free model + sky); "observed" =
    # Poisson(raw counts of one observed image, drawn with ``observed_seed``), i.e. a
    # parametric bootstrap of a single observation
    around: str = "model"
    observed_seed: int = 1
    seed: int = 0
    prior_sigma: float = None  # Gaussian prior sd on every coefficient [count arcsec]; None = flat
    # the telescope: ``psf`` (a nsmass.model.psf.PSF) is the fit's; the images are made with
    # ``sim_psf`` (a preset ``scale -> PSF`` rendered at the simulator's own sub-pixel scale,
    # or a PSF sampled there; default: ``psf``) by the simulator's independent route
    psf: object = None
    sim_psf: object = None
    # the lens's own light in the fit ("point": one more marginalised amplitude, flat prior);
    # the images carry ``sim.lens_flux`` photons of it either way
    lens_light: str = None

    def __post_init__(self):
        if self.variance not in ("data", "model"):
            raise InputError(f"variance must be 'data' or 'model', got {self.variance!r}")
        if self.objective not in OBJECTIVES:
            raise InputError(f"objective must be one of {tuple(OBJECTIVES)}, got {self.objective!r}")
        if self.around not in ("model", "observed"):
            raise InputError(f"around must be 'model' or 'observed', got {self.around!r}")
        if self.method not in ("fast", "direct"):
            raise InputError(f"method must be 'fast' or 'direct', got {self.method!r}")
        lo, hi = self.bracket
        if not (0 < lo < hi):
            raise InputError(f"theta_E bracket must satisfy 0 < lo < hi, got {self.bracket}")
        validate_lens(self.sim.grid, self.sim.lens_pix)
        if self.prior_sigma is not None:
            prior_precision(self.prior_sigma, self.basis)  # validates
        for name in ("n_grid", "grid_points"):
            if int(getattr(self, name)) < 3:
                raise InputError(f"{name} must be >= 3, got {getattr(self, name)}")
        if self.lens_light not in (None, "point"):
            raise InputError(f"lens light must be None or 'point', got {self.lens_light!r}")
        if self.psf is not None:
            from ..model.instrument import Instrument
            from ..model.psf import PSF

            if not isinstance(self.psf, PSF):
                raise InputError("the campaign's fit PSF must be a nsmass.model.psf.PSF")
            Instrument(self.sim.grid, self.psf)  # refuses a PSF the image cannot represent

    @property
    def simulator_psf(self):
        """What the simulator convolves with (None = no PSF)."""
        return self.psf if self.sim_psf is None else self.sim_psf

    def _psf_identity(self):
        from ..model.psf import PSF

        def ident(p):
            if p is None:
                return None
            if not isinstance(p, PSF):  # a preset: identified by its rendering at the simulator's scale
                p = p(self.sim.grid.pixscale / int(self.sim.supersample))
            return {"name": p.name, "scale": p.scale, "kind": p.kind,
                    "kernel_sha256": p.kernel_sha256[:16]}

        return ident(self.psf), ident(self.simulator_psf)

    def to_dict(self):
        d = asdict(self)
        d["bracket"] = list(self.bracket)
        d["sim"]["lens_pix"] = list(self.sim.lens_pix)
        d["psf"], d["sim_psf"] = self._psf_identity()
        return d

    def digest(self):
        """Identity of the campaign for checkpoints: the configuration, the optimiser's
        constants and the nsmass version (a resume across versions is refused)."""
        ident = {"spec": self.to_dict(), "optimiser": OPTIMISER_CONSTANTS, "nsmass": __version__}
        return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]


def campaign_bytes(spec):
    """Peak bytes of a campaign: the simulation, one likelihood build per realisation, and
    (fixed variance) the Cholesky tables ``grid_points x K^2`` and near projections."""
    grid, basis = spec.sim.grid, spec.basis
    sim = spec.sim.memory_bytes()
    if spec.method == "direct":
        need = sim + design_bytes(grid.npix, basis.size)
        if spec.psf is not None:
            from ..model.instrument import Instrument

            need += basis.size * Instrument(grid, spec.psf).bytes_per_column()
        return need
    if spec.psf is not None or spec.lens_light is not None:  # the convolved series, built per realisation
        from ..model.instrument import Instrument
        from .expansion_psf import convolved_bytes

        return sim + convolved_bytes(Instrument(grid, spec.psf), basis, spec.order, spec.bracket[1], spec.eps_max)
    need = sim + likelihood_bytes(grid, basis, "fast", spec.bracket[1], spec.order, spec.eps_max)
    if spec.variance == "model":
        nn = near_count(grid, spec.bracket[1], basis, spec.eps_max)
        need += spec.grid_points * basis.size * (basis.size + nn) * 8
    return need


@dataclass
class CampaignResult:
    spec: CampaignSpec
    best: np.ndarray  # (n,) best-fit theta_E per realisation, in realisation order
    neg2lnl: np.ndarray
    curvature: np.ndarray  # d^2(-2lnL)/dtheta^2 at the best fit

    def summary(self):
        return summarise(self.best)


def summarise(best):
    """``median``, ``err_minus`` (median - 16th pct), ``err_plus`` (84th - median),
    ``scatter`` (half the 16-84 range: :func:`~nsmass.inference.rules.scatter`, the sigma
    every command quotes), ``std`` and ``n`` of best-fit values."""
    b = np.asarray(best, float)
    p16, p50, p84 = np.percentile(b, [16, 50, 84])
    return {
        "median": float(p50),
        "err_minus": float(p50 - p16),
        "err_plus": float(p84 - p50),
        "scatter": 0.5 * float(p84 - p16),
        "std": float(np.std(b, ddof=1)) if b.size > 1 else float("nan"),
        "n": int(b.size),
    }


def _vertex_on_grid(ts, f):
    """Minimum of tabulated ``f`` by the parabola through the best point and its
    neighbours; returns ``(t, f(t), f''(t))``."""
    i = jnp.clip(jnp.argmin(jnp.where(jnp.isfinite(f), f, jnp.inf)), 1, ts.shape[0] - 2)
    a, b = ts[i - 1], ts[i]
    fa, fb, fc = f[i - 1], f[i], f[i + 1]
    h = b - a  # uniform grid
    curv = (fa - 2 * fb + fc) / h**2
    step = jnp.where(curv > 0, -0.5 * (fc - fa) / (h * jnp.where(curv > 0, curv, 1.0)), 0.0)
    step = jnp.clip(step, -h, h)
    return b + step, fb + 0.5 * (fc - fa) / h * step + 0.5 * curv * step**2, curv


# Compiled campaigns kept in memory, bounded by their size: an entry holds its compiled loop
# and, through a PSF, its convolved far-field terms (GBs at the paper's size with a halo
# kernel) -- with 8 kept regardless of size, `reproduce telescope` (28 campaigns in one
# process) grew to 24 GB and was killed.  The newest entry is always kept; older ones go
# once the entries' campaign_bytes sum past BATCH_CACHE_BYTES, or past BATCH_CACHE_ENTRIES.
BATCH_CACHE_BYTES = 512 * 2**20
BATCH_CACHE_ENTRIES = 16
_CacheInfo = namedtuple("CacheInfo", "hits misses maxsize currsize")


def _bounded_cache(size_of):
    """An LRU cache of a one-argument function whose entries' total ``size_of(arg)`` is
    bounded (``cache_info``/``cache_clear`` as functools' caches)."""
    def decorate(fn):
        entries = OrderedDict()  # arg -> (value, bytes)
        stats = {"hits": 0, "misses": 0}

        @wraps(fn)
        def cached(arg):
            if arg in entries:
                entries.move_to_end(arg)
                stats["hits"] += 1
                return entries[arg][0]
            stats["misses"] += 1
            value = fn(arg)
            entries[arg] = (value, int(size_of(arg)))
            while len(entries) > 1 and (len(entries) > BATCH_CACHE_ENTRIES
                                        or sum(b for _, b in entries.values()) > BATCH_CACHE_BYTES):
                entries.popitem(last=False)
            return value

        cached.cache_info = lambda: _CacheInfo(stats["hits"], stats["misses"], BATCH_CACHE_ENTRIES, len(entries))
        cached.cache_clear = entries.clear
        return cached

    return decorate


@_bounded_cache(campaign_bytes)
def _make_batch_fn(spec):
    """A jitted function ``keys (B, 2) -> (best, fmin, curvature, rcond)`` for a batch.

    Three routes, one optimiser family:
    * ``method="direct"``: dense design matrix, grid + successive parabolic steps;
    * ``"fast"`` with ``variance="data"``: far-field series rebuilt per realisation;
    * ``"fast"`` with ``variance="model"``: C^-1 factorised once on a fine theta_E grid
      (``grid_points``) and shared by all realisations; the minimum is the parabola
      through the best grid point and its neighbours.
    """
    sim, basis = spec.sim, spec.basis
    grid = sim.grid
    zx, zy = sim.lens_arcsec
    mu = mean_counts(sim, psf=spec.simulator_psf)
    sky = sim.sky_per_pixel
    lo, hi = spec.bracket
    fixed_w = 1.0 / (mu + sky)
    tables = None
    aux = None  # what a route hands its compiled loop as an argument (the PSF route: F)
    prior = None if spec.prior_sigma is None else prior_precision(spec.prior_sigma, basis)
    light = spec.lens_light
    if prior is not None and light is not None:  # a flat prior on the lens's flux
        prior = jnp.concatenate([prior, jnp.zeros(1)])
    objective = OBJECTIVES[spec.objective]
    if spec.around == "observed":
        lam = poisson(jax.random.PRNGKey(spec.observed_seed), mu + sky)
    else:
        lam = mu + sky

    if spec.method == "fast" and (spec.psf is not None or light is not None):
        # through the telescope (and/or with the lens's light): the convolved far-field
        # series, assembled per realisation (its normal matrix holds the weights)
        from ..model.instrument import Instrument
        from .expansion_psf import convolved_parts, psf_expansion_marginal

        # the PSF's FFTs of the far-field terms once per campaign: the loop takes them as an
        # argument (not a constant of the program: 175 MB at the paper's size)
        _, aux, terms_fn = convolved_parts(Instrument(grid, spec.psf), basis, zx, zy, order=spec.order, theta_max=hi,
                                           eps_max=spec.eps_max, lens_light=light)

        def likelihood(d, w, F):
            terms = terms_fn(d, w, F)
            return lambda t: psf_expansion_marginal(terms, t, zx, zy, basis=basis, prior_precision=prior,
                                                    lens_light=light)
    elif spec.method == "fast":
        r = near_radius(hi, basis.beta, basis.n_max, spec.eps_max, pixscale=grid.pixscale)
        near_idx = tuple(int(i) for i in near_pixels(grid, zx, zy, r))
        kw = dict(grid=grid, basis=basis, order=spec.order, near_idx=near_idx)
        if spec.variance == "model":
            H = jax.jit(lambda w: normal_series(w, zx, zy, **kw))(fixed_w)
            t0 = assemble_terms(H, mu, fixed_w, zx, zy, theta_max=hi, **kw)
            ts = jnp.linspace(lo, hi, spec.grid_points)
            tables = jax.jit(lambda: fixed_weight_tables(H, t0.near_x, t0.near_y, t0.near_w, ts, zx, zy, basis,
                                                         prior))()
            check_conditioning(tables.rcond, beta=basis.beta, n_max=basis.n_max, pixscale=grid.pixscale,
                               field=max(grid.field))

        def likelihood(d, w, _):
            terms = assemble_terms(normal_series(w, zx, zy, **kw), d, w, zx, zy, theta_max=hi, **kw)
            return lambda t: expansion_marginal(terms, t, zx, zy, basis, prior)
    elif spec.psf is not None or light is not None:
        from ..model.instrument import Instrument
        from .fit import _direct_design

        design = _direct_design(grid, basis, zx, zy, None if spec.psf is None else Instrument(grid, spec.psf), light)

        def likelihood(d, w, _):
            return lambda t: marginal_likelihood(design(t), d.ravel(), w.ravel(), prior)
    else:
        x, y = grid.coordinates()
        x, y = jnp.asarray(x.ravel()), jnp.asarray(y.ravel())

        def likelihood(d, w, _):
            return lambda t: marginal_likelihood(lensed_design(x, y, basis, zx, zy, t), d.ravel(), w.ravel(), prior)

    def one(raw, aux):
        d = raw - sky
        if tables is not None:
            P = projection_series(d, fixed_w, zx, zy, **kw)
            dn = d.ravel()[np.asarray(near_idx, dtype=int)]
            f = fixed_weight_neg2lnl(tables, P, jnp.sum(fixed_w * d * d), dn)
            f = objective(f - tables.logdet, tables.logdet)
            t, fmin, h = _vertex_on_grid(tables.thetas, f)
            return t, fmin, h, jnp.min(tables.rcond), jnp.zeros((), jnp.int32)
        if spec.variance == "data":  # sigma^2 = raw counts: a zero count is an infinite weight
            n_zero = jnp.sum(raw <= 0).astype(jnp.int32)
            w = 1.0 / jnp.where(raw > 0, raw, 1.0)
        else:
            n_zero = jnp.zeros((), jnp.int32)
            w = fixed_w
        fn = likelihood(d, w, aux)
        def obj(t):  # the conditioning of the best fit comes from the evaluation that found it
            r = fn(t)
            return objective(r.neg2lnl - r.logdet, r.logdet), r.rcond

        t, fmin, h, rcond = minimise_parabolic(obj, lo, hi, spec.n_grid, spec.n_iter, has_aux=True)
        return t, fmin, h, rcond, n_zero

    # lax.map, not vmap: a vmapped Newton loop (while + batched Cholesky) deadlocked
    # XLA:CPU in jax 0.10.2; one compiled sequential loop per batch costs nothing on CPU.
    batch = jax.jit(lambda raws, aux: jax.lax.map(lambda r: one(r, aux), raws))

    def run(keys):
        return batch(poisson_draws(keys, lam), aux)

    # the same fits of given images (B, ny, nx) [counts], e.g. drawn elsewhere
    run.fit_images = lambda raws: batch(jnp.asarray(raws, mu.dtype), aux)
    return run


@jax.jit
def poisson_draws(keys, lam):
    """``Poisson(lam)`` images (B, ny, nx), one per key (B, 2): a campaign's realisations.

    The expected counts are an argument, so campaigns of one image shape and batch size
    share this program (a grid of theta_E or lens positions compiles it once); inside each
    campaign's fit program the sampler's two rejection loops and their Threefry rounds
    were ~0.6 s of its ~1.4 s compilation on CPU."""
    return jax.lax.map(lambda k: poisson(k, lam), keys)


def _load_checkpoint(path, spec, n):
    """Finished realisations from a checkpoint; anything that is not a checkpoint of this
    campaign is refused with the reason (never silently restarted or mixed)."""
    path = Path(path)
    if not path.exists():
        return {}
    if path.is_dir():
        raise InputError(f"checkpoint {path} is a directory: give a file name such as mc.npz")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = {"digest", "index", "best", "neg2lnl", "curvature"} - set(z.files)
            if missing:
                raise InputError(f"checkpoint {path} is not an nsmass campaign checkpoint (missing "
                                 f"{', '.join(sorted(missing))}): use another --checkpoint path or delete it")
            if str(z["digest"]) != spec.digest():
                raise InputError(
                    f"checkpoint {path} belongs to a different campaign configuration or nsmass version; "
                    "use another --checkpoint path or delete it")
            rows = zip(z["index"], z["best"], z["neg2lnl"], z["curvature"])
            return {int(i): (float(b), float(f), float(h)) for i, b, f, h in rows if i < n}
    except InputError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise InputError(f"checkpoint {path} cannot be read (truncated, or not an .npz file): {exc}; "
                         "delete it to start afresh") from exc


def checkpoint_count(path):
    """Realisations stored in a checkpoint file (0 if absent or unreadable)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return int(z["index"].size)
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return 0


def _save_checkpoint(path, spec, done):
    import io as _io

    from ..observation.io import atomic_write_bytes

    idx = np.array(sorted(done), dtype=np.int64)
    vals = np.array([done[i] for i in idx], dtype=float).reshape(-1, 3)
    buf = _io.BytesIO()
    np.savez(buf, index=idx, best=vals[:, 0], neg2lnl=vals[:, 1], curvature=vals[:, 2],
             digest=np.array(spec.digest()), spec=np.array(json.dumps(spec.to_dict())))
    atomic_write_bytes(path, buf.getvalue())


def campaign_realisations(spec, idx, batch):
    """Realisations ``idx`` (at most ``batch`` of them) of ``spec``: ``(theta_hat, -2 ln L at
    it, curvature)`` arrays.  One compiled batch of constant shape ``batch`` (padded), so the
    numbers of realisation ``i`` do not depend on which others share its batch, nor on the
    process that computes it (``nsmass grid`` on Dask workers)."""
    idx = [int(i) for i in idx]
    if not 1 <= len(idx) <= batch:
        raise InputError(f"a batch holds 1 to {batch} realisations, got {len(idx)}")
    fn = _make_batch_fn(spec)
    base = jax.random.PRNGKey(spec.seed)
    pad = idx + [idx[-1]] * (batch - len(idx))  # constant batch shape: one compilation
    keys = jnp.stack([jax.random.fold_in(base, i) for i in pad])
    t, f, h, rc, nz = (np.asarray(a)[: len(idx)] for a in fn(keys))
    if np.any(nz > 0):
        k = int(np.argmax(nz > 0))
        raise ZeroCountError(
            f"realisation {idx[k]} has {int(nz[k])} zero-count pixel(s): with sigma^2 = raw counts (the "
            "paper's variance) they get an infinite weight. Use --variance model (sigma^2 = expected "
            "counts), or more photons / sky")
    check_conditioning(rc, beta=spec.basis.beta, n_max=spec.basis.n_max, pixscale=spec.sim.grid.pixscale,
                       field=max(spec.sim.grid.field))
    return t, f, h


_TASK_SPECS = {}  # a Dask worker's last campaign, by digest (a new unpickled spec per task would recompile)


def campaign_task(spec, idx, batch):
    """:func:`campaign_realisations` as a Dask task: float64, the compilation cache, and one
    campaign object kept per worker process so that its compiled batch is reused."""
    from .. import enable_compilation_cache

    jax.config.update("jax_enable_x64", True)
    enable_compilation_cache()
    d = spec.digest()
    if d not in _TASK_SPECS:
        _TASK_SPECS.clear()
        _TASK_SPECS[d] = spec
    return campaign_realisations(_TASK_SPECS[d], idx, batch)


def run_campaign(spec, n, *, checkpoint=None, batch=8, progress=True, desc=None, client=None):
    """Run (or resume) ``n`` realisations of ``spec``; returns a :class:`CampaignResult`.
    ``client``: a ``distributed.Client``; the batches then run as its tasks (retried if a
    worker dies), results and checkpoints gathered here, the numbers the same as serially."""
    n = int(n)
    if n < 1:
        raise InputError(f"number of realisations must be >= 1, got {n}")
    if int(batch) != batch or batch < 1:
        raise InputError(f"batch must be an integer >= 1, got {batch!r}")
    batch = int(batch)
    done = _load_checkpoint(checkpoint, spec, n) if checkpoint else {}
    todo = [i for i in range(n) if i not in done]
    if todo:
        require_memory(campaign_bytes(spec), f"a campaign with {spec.basis.size} shapelets on "
                                             f"{spec.sim.grid.npix} pixels ({spec.method} path, variance "
                                             f"{spec.variance})", "lower n_max, the field or grid_points")
    bar = tqdm(total=n, initial=n - len(todo), disable=not progress, desc=desc or "realisations", unit="fit")
    try:
        chunks = [todo[start:start + batch] for start in range(0, len(todo), batch)]
        if client is not None:
            from distributed import as_completed

            futs = {client.submit(campaign_task, spec, idx, batch, pure=False, retries=3): idx for idx in chunks}
            results = ((futs[fut], fut.result()) for fut in as_completed(futs))
        else:
            results = ((idx, campaign_realisations(spec, idx, batch)) for idx in chunks)
        for idx, (t, f, h) in results:
            for i, ti, fi, hi_ in zip(idx, t, f, h):
                done[i] = (float(ti), float(fi), float(hi_))
            if checkpoint:
                _save_checkpoint(checkpoint, spec, done)
            bar.update(len(idx))
    finally:
        bar.close()
    vals = np.array([done[i] for i in range(n)], dtype=float).reshape(n, 3)
    return CampaignResult(spec, vals[:, 0], vals[:, 1], vals[:, 2])
