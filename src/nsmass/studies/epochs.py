"""What a second epoch buys: ``nsmass reproduce epochs`` (docs/reproduction/epochs.md).

A pulsar moving at mu passes a galaxy; at the first epoch it sits where Table 1 puts it
((2.5, -2.5) pixels from the galaxy's centre).  At equal total exposure (galaxy photons
and sky split evenly between the frames), through the 30-m J-band PSF:

* ``one``        -- one epoch, all the photons;
* ``half``       -- one epoch with half of them: what each two-frame configuration's
  lensed frame would give alone;
* ``mu50``       -- two epochs a year apart, mu = 50 mas/yr: the lens has moved 12.5
  pixels (4-mas pixels) along +x;
* ``mu100``      -- the same at 100 mas/yr (25 pixels);
* ``unlensed``   -- one lensed frame and one in which the lens is off the field (an
  unlensed image of the same galaxy).

Each configuration is a Monte-Carlo campaign: realisation ``i`` draws frame ``k`` with the
key ``fold_in(fold_in(PRNGKey(seed), i), k)`` from the simulator's own route (5x5 sub-pixel
ray tracing, its own rendering of the Airy PSF), and fits theta_E jointly with the
convolved far-field series of every frame (:mod:`~nsmass.inference.joint`: shared
coefficients, normal equations summed), sigma^2 = raw counts as in the paper.  Two sources:
the paper's cored de Vaucouleurs galaxy and a real, clumpy HST galaxy (AEGIS, from
``../shared/data/galaxies``; skipped when that is absent).
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from ..errors import InputError
from ..inference.rules import at_bracket_edge
from ..model.bands import diffraction_limited
from ..model.simulate import SimulationConfig, mean_counts
from ..observation.io import atomic_write_text, write_json
from .paper import PAPER_BASIS, QUICK

__all__ = ["CONFIGS", "SOURCES", "run_epochs", "epoch_frames", "epochs_markdown"]

LENS1 = (2.5, -2.5)
OFF_FRAME = (60.5, 0.5)  # off the paper's 71x71 field and the quick 31x31 one
PIX_PER_MAS = 1 / 4.0  # 4-mas pixels

CONFIGS = {
    "one": ("one epoch", [(1.0, LENS1)]),
    "half": ("one epoch, half the exposure (the reference for what a 2nd frame adds)", [(0.5, LENS1)]),
    "mu50": ("two epochs a year apart, mu = 50 mas/yr", [(0.5, LENS1), (0.5, (LENS1[0] + 50 * PIX_PER_MAS, LENS1[1]))]),
    "mu100": ("two epochs a year apart, mu = 100 mas/yr",
              [(0.5, LENS1), (0.5, (LENS1[0] + 100 * PIX_PER_MAS, LENS1[1]))]),
    "unlensed": ("one lensed + one unlensed frame", [(0.5, LENS1), (0.5, OFF_FRAME)]),
}
SOURCES = ("paper", "aegis")


def _j_band(scale):
    return diffraction_limited("J", scale)


def _source(name, shared):
    from ..model.simulate import SourceProfile

    if name == "paper":
        return SourceProfile()
    from ..observation.io import read_real_galaxy
    from ..model.sources import from_stamp

    cat = Path(shared) / "data" / "galaxies" / "AEGIS_F814w_catalog.fits"
    if not cat.exists():
        raise InputError(f"the real galaxy needs {cat} (../shared/data/galaxies)")
    stamp, meta = read_real_galaxy(cat, 1)
    # its 156-pixel stamp scaled to 0.3": the fitted box holds the bulge and inner structure
    return from_stamp(stamp, 0.3, sky=meta["NOISE_MEAN"], smooth_pix=1.0, name=f"AEGIS {meta['IDENT']}")


def epoch_frames(config, source, *, theta_e=0.01, quick=False, photons=3.5e6):
    """The :class:`SimulationConfig` of each frame of a configuration (the photons split)."""
    grid = QUICK["grid"] if quick else SimulationConfig().grid
    return [SimulationConfig(theta_e=theta_e, lens_pix=tuple(z), grid=grid, photons=f * photons, source=source,
                             supersample=5) for f, z in CONFIGS[config][1]]


def _batch_fn(frames, basis, bracket, *, order=8, eps_max=0.7, n_grid=11, n_iter=6):
    """``keys (B, 2) -> (best, curvature, rcond, n_zero)``: joint fits of B realisations."""
    from ..inference.expansion_psf import convolved_parts, psf_expansion_normal
    from ..inference.joint import joint_normal
    from ..inference.marginal import solve_normal
    from ..inference.montecarlo import poisson_draws
    from ..inference.optimize import minimise_parabolic
    from ..model.instrument import Instrument

    lo, hi = bracket
    parts, Fs = [], []
    for cfg in frames:
        sky = float(cfg.sky_per_pixel)
        lam = mean_counts(cfg, psf=_j_band) + sky  # the expected raw counts
        zx, zy = cfg.lens_arcsec
        _, F, terms_fn = convolved_parts(Instrument(cfg.grid, _j_band(cfg.grid.pixscale / 2)), basis, zx, zy,
                                         order=order, theta_max=hi, eps_max=eps_max)
        parts.append((lam, sky, zx, zy, terms_fn))
        Fs.append(F)
    K, flags = basis.size, (False,) * len(frames)

    def one(raws, Fs):
        terms, n_zero = [], 0
        for raw, (_, sky, zx, zy, terms_fn), F in zip(raws, parts, Fs):
            n_zero = n_zero + jnp.sum(raw <= 0).astype(jnp.int32)
            terms.append((terms_fn(raw - sky, 1.0 / jnp.where(raw > 0, raw, 1.0), F), zx, zy))

        def fn(t):
            A, P, dWd = joint_normal([psf_expansion_normal(T, t, zx, zy, basis=basis) + (T.dWd,)
                                      for T, zx, zy in terms], K, flags)
            return solve_normal(A, P, dWd)

        def obj(t):
            r = fn(t)
            return r.neg2lnl, r.rcond

        t, _, h, rcond = minimise_parabolic(obj, lo, hi, n_grid, n_iter, has_aux=True)
        return t, h, rcond, n_zero

    batch = jax.jit(lambda raws, Fs: jax.lax.map(lambda r: one(r, Fs), raws))

    def draws(keys):  # frame k of realisation i: Poisson(mu_k + sky_k), key fold_in(key_i, k)
        return tuple(poisson_draws(jax.vmap(lambda key: jax.random.fold_in(key, k))(keys), lam)
                     for k, (lam, *_) in enumerate(parts))

    return lambda keys: batch(draws(keys), tuple(Fs))


def run_config(config, source_name, *, n, seed=0, quick=False, theta_e=0.01, shared=None, batch=8, progress=True,
               out=None):
    """One configuration's campaign (its result cached as JSON in ``out/runs``: a rerun
    skips it); returns the row."""
    from ..inference.marginal import check_conditioning

    cache = None if out is None else Path(out) / "runs" / f"{source_name}_{config}_{n}_{seed}.json"
    if cache is not None and cache.exists():
        import json

        return json.loads(cache.read_text())
    basis = QUICK["basis"] if quick else PAPER_BASIS
    source = _source(source_name, shared)
    frames = epoch_frames(config, source, theta_e=theta_e, quick=quick)
    bracket = (0.2 * theta_e, 2.0 * theta_e)
    fn = _batch_fn(frames, basis, bracket)
    root = jax.random.PRNGKey(seed)
    best, curv, rc, nz = [], [], [], []
    with tqdm(total=n, disable=not progress, desc=f"{source_name} {config}", unit="fit") as bar:
        for i0 in range(0, n, batch):
            idx = np.arange(i0, i0 + batch)
            keys = jnp.stack([jax.random.fold_in(root, int(i)) for i in idx])
            t, h, r, z = (np.asarray(v) for v in fn(keys))
            m = idx < n
            best.append(t[m]), curv.append(h[m]), rc.append(r[m]), nz.append(z[m])
            bar.update(int(m.sum()))
    best, curv, rc, nz = (np.concatenate(v) for v in (best, curv, rc, nz))
    check_conditioning(rc, beta=basis.beta, n_max=basis.n_max, pixscale=frames[0].grid.pixscale,
                       field=max(frames[0].grid.field), what="joint normal matrix")
    se = float(best.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
    lo, hi = bracket
    row = {"source": source_name, "source_name": getattr(source, "name", source.kind), "config": config,
           "description": CONFIGS[config][0], "theta_e": theta_e, "n": int(n),
           "frames": [{"photons": f.photons, "lens_pix": list(f.lens_pix)} for f in frames],
           "mean": float(best.mean()), "std": float(best.std(ddof=1)) if n > 1 else float("nan"),
           "sigma_curv": float(np.median(np.sqrt(2.0 / curv[curv > 0]))) if np.any(curv > 0) else float("nan"),
           "bias": float(best.mean() - theta_e), "bias_se": float((best.mean() - theta_e) / se) if se > 0 else None,
           "at_bracket_edge": int(np.sum(at_bracket_edge(best, lo, hi))),
           "zero_count_pixels": int(nz.sum()), "best": best.tolist()}
    if cache is not None:
        write_json(cache, row)
    return row


def _rel(v, theta, fmt=".4f"):
    """``v / theta`` formatted, or '-' where the number is undetermined (None, NaN)."""
    if v is None or not np.isfinite(v):
        return "-"
    return format(v / theta, fmt)


def epochs_markdown(rows, quick):
    head = ("| source | configuration | σ_MC/θ_E | σ_curv/θ_E | bias/θ_E | bias (se) | σ_MC vs one epoch | N |\n"
            "|---|---|---|---|---|---|---|---|\n")
    out = []
    for r in rows:
        one = next((q for q in rows if q["source"] == r["source"] and q["config"] == "one"), None)
        ratio = _rel(r["std"], one["std"], ".2f") if one and one["std"] else "-"
        bse = "-" if r["bias_se"] is None else f"{r['bias_se']:+.1f}"
        out.append(f"| {r['source_name']} | {r['description']} | {_rel(r['std'], r['theta_e'])} | "
                   f"{_rel(r['sigma_curv'], r['theta_e'])} | {_rel(r['bias'], r['theta_e'], '+.4f')} | {bse} | "
                   f"{ratio} | {r['n']} |")
    note = ("\n*Quick settings (31×31 pixels, 81 shapelets): a check of the pipeline, not the paper's numbers.*\n"
            if quick else "")
    return head + "\n".join(out) + "\n" + note


def run_epochs(out, n=100, seed=0, quick=False, sources=SOURCES, configs=None, theta_e=0.01, shared=None,
               batch=8, progress=True):
    """All campaigns; writes ``epochs.json``, ``epochs.md`` and ``epochs.png`` in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    configs = list(CONFIGS) if configs is None else list(configs)
    rows = [run_config(c, s, n=n, seed=seed, quick=quick, theta_e=theta_e, shared=shared, batch=batch,
                       progress=progress, out=out) for s in sources for c in configs]
    md = ("# Several epochs: θ_E precision and bias at equal total exposure (30-m J-band PSF)\n\n"
          + epochs_markdown(rows, quick))
    atomic_write_text(out / "epochs.md", md)
    write_json(out / "epochs.json", {"rows": rows, "n": n, "seed": seed, "quick": quick, "theta_e": theta_e})
    _figure(rows, out / "epochs.png")
    return rows


def _figure(rows, path):
    from ..plots import plot_scatter_and_bias

    names = {r["source"]: r["source_name"] for r in rows}
    plot_scatter_and_bias(rows, "source", "config", path, series_label=names.get,
                          title="equal total exposure, 30-m J band")
