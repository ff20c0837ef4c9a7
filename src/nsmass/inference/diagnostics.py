"""The ArviZ summary of a lens posterior, with the warnings a user must not miss.

:func:`summarize` returns one row per quantity (``theta_e``, ``mass``, ``distance``,
``lens_x``, ``lens_y``, and ``sky``/``parallax``/``lens_flux`` where sampled) with mean, sd, the 68 %
and 95 % highest-density intervals, MCSE of mean and sd, bulk and tail ESS and R-hat,
plus a list of warnings:

* divergent transitions (any);
* R-hat > 1.01 or fewer than 2 chains (R-hat then cannot be computed);
* bulk or tail ESS < 100 per chain (Vehtari et al. 2021's threshold for reliable R-hat
  and MCSE);
* transitions that hit the maximum tree depth (> 1 %);
* E-BFMI < 0.3 in any chain (poorly explored energy: heavy tails, bad preconditioning);
* a sampled quantity with zero variance, or a chain whose mean acceptance is < 0.2: a
  chain that did not move (too short a warmup, a bad step size).

A quantity the model holds fixed (a lens position without an astrometric error, a known
sky) is reported with its value and ``fixed = True`` and no diagnostics; "fixed" comes
from the model specification stored with the posterior, never from a zero spread.
The intervals are highest-density intervals (``az.hdi``), named as ArviZ names them:
``hdi_16%``/``hdi_84%`` are the ends of the 68 % HDI, ``hdi_2.5%``/``hdi_97.5%`` of the 95 %.
"""

import json

import arviz as az
import numpy as np

__all__ = ["summarize", "SUMMARY_VARS", "convergence_warnings", "ppc_pvalue", "PPC_P_MIN"]

SUMMARY_VARS = ("theta_e", "mass", "distance", "lens_x", "lens_y", "reg_x", "reg_y", "parallax", "sky", "lens_flux")
COLUMNS = ("mean", "sd", "hdi_2.5%", "hdi_16%", "hdi_84%", "hdi_97.5%", "mcse_mean", "mcse_sd", "ess_bulk",
           "ess_tail", "r_hat")
RHAT_MAX = 1.01
ESS_PER_CHAIN_MIN = 100
BFMI_MIN = 0.3
ACCEPT_MIN = 0.2
# a posterior-predictive p-value below this (a 3-sigma one-sided tail) says the model does
# not reproduce the data
PPC_P_MIN = 0.00135


def ppc_pvalue(idata):
    """Posterior-predictive p-value of the chi^2 discrepancy (Gelman, Meng & Stern 1996):
    ``T(y, draw) = sum (y - model_image - sky)^2 / variance`` over unmasked pixels, and the
    fraction of the stored predictive draws whose replicated counts have ``T >= T(observed)``.
    ``variance`` is the posterior's ``constant_data`` map (the fit's, or the data's own for a
    Poisson fit), the same fixed weights for both.  None when the posterior holds no
    predictive draws of one frame's ``counts`` and ``model_image``."""
    pp, obs = idata.get("posterior_predictive"), idata.get("observed_data")
    if pp is None or obs is None or not {"counts", "model_image"} <= set(pp) or "counts" not in obs:
        return None
    rep, mu, y = (np.asarray(v, float) for v in (pp["counts"], pp["model_image"], obs["counts"]))
    cd = idata.constant_data
    w = 1.0 / np.asarray(cd["variance"], float)
    if "mask" in cd:
        w = np.where(np.asarray(cd["mask"]).astype(bool), 0.0, w)
    if "sky" in idata.posterior:
        sky = np.asarray(idata.posterior["sky"].sel(draw=pp["draw"].values), float)[..., None, None]
    else:
        spec = json.loads(idata.posterior.attrs.get("nsmass_spec", "{}"))
        sky = float(spec.get("sky", 0.0)) if not isinstance(spec.get("sky"), dict) else 0.0
    t_obs = np.sum(w * (y - mu - sky) ** 2, axis=(-2, -1))
    t_rep = np.sum(w * (rep - mu - sky) ** 2, axis=(-2, -1))
    return float(np.mean(t_rep >= t_obs))


def _interval(x, prob):
    lo, hi = np.asarray(az.hdi(np.ravel(x), hdi_prob=prob)).ravel()
    return float(lo), float(hi)


def _mcse_sd(x):
    """MCSE of the sd by the delta method on ``(x - mean)^2`` with its own ESS (arviz
    0.23's ``mcse(method="sd")`` fails under numpy >= 2.4)."""
    d2 = (x - x.mean()) ** 2
    ess = float(np.ravel(az.ess(d2, method="mean"))[0])
    sd = float(np.sqrt(d2.mean()))
    return float(np.sqrt(d2.var(ddof=1) / ess) / (2 * sd))


def fixed_by_model(idata):
    """Names the model holds constant, from the stored specification (``nsmass_spec``)."""
    raw = idata.posterior.attrs.get("nsmass_spec")
    if not raw:
        return set()
    spec = json.loads(raw)
    frames = spec if isinstance(spec, list) else [spec]  # several frames: one spec each
    fixed = set()
    if all(float(f.get("lens", {}).get("sigma_pix", 1.0)) == 0.0 for f in frames):
        fixed |= {"lens_x", "lens_y"}
    if not any(isinstance(f.get("sky"), dict) for f in frames):
        fixed.add("sky")
    return fixed


def _variables(post, names):
    """``(label, name, values (chain, draw), dataset)`` per summarised scalar: a variable with
    one more dimension (e.g. ``lens_x`` over frames) gives one row per entry, ``lens_x[1]``..."""
    for name in names:
        da = post[name]
        if da.ndim == 2:
            yield name, name, np.asarray(da.values, float), post[[name]]
        elif da.ndim == 3 and da.shape[2] <= 16:
            dim = da.dims[2]
            for i in range(da.shape[2]):
                sub = post[[name]].isel({dim: i})
                yield f"{name}[{i + 1}]", name, np.asarray(sub[name].values, float), sub


def summarize(idata, var_names=None):
    """``(rows, warnings)``: rows is a dict name -> dict of :data:`COLUMNS` (+ ``fixed``)."""
    post = idata.posterior
    names = [v for v in (var_names or SUMMARY_VARS) if v in post.data_vars]
    n_chains = post.sizes["chain"]
    declared = fixed_by_model(idata)
    rows, warn = {}, []
    for name, base, x, ds in _variables(post, names):
        if base in declared or np.ptp(x) == 0:
            rows[name] = {c: float("nan") for c in COLUMNS} | {"mean": float(x.flat[0]), "sd": float(np.std(x)),
                                                             "fixed": base in declared}
            if base not in declared:
                warn.append(f"{name} is sampled but never changed in {x.size} draws: the chains are stuck "
                            "(raise --warmup, check the step size and the priors); nothing here is a posterior")
            continue
        row = {"mean": float(x.mean()), "sd": float(x.std(ddof=1))}
        row["hdi_2.5%"], row["hdi_97.5%"] = _interval(x, 0.95)
        row["hdi_16%"], row["hdi_84%"] = _interval(x, 0.68)
        row["mcse_mean"] = float(az.mcse(ds, method="mean")[base])
        row["mcse_sd"] = _mcse_sd(x)
        row["ess_bulk"] = float(az.ess(ds, method="bulk")[base])
        row["ess_tail"] = float(az.ess(ds, method="tail")[base])
        row["r_hat"] = float(az.rhat(ds)[base]) if n_chains > 1 else float("nan")
        row["fixed"] = False
        rows[name] = row
    warn.extend(convergence_warnings(idata, rows))
    return rows, warn


def convergence_warnings(idata, rows):
    post = idata.posterior
    warn = list(json.loads(post.attrs.get("nsmass_notes", "[]")))
    n_chains, n_draws = post.sizes["chain"], post.sizes["draw"]
    stats = getattr(idata, "sample_stats", None)
    if stats is not None and "diverging" in stats:
        n_div = int(np.asarray(stats["diverging"]).sum())
        if n_div:
            warn.append(f"{n_div} divergent transitions out of {n_chains * n_draws}: the posterior is not reliable "
                        "(raise --target-accept, check the lens prior against the data)")
    if n_chains < 2:
        warn.append("only one chain: R-hat cannot be computed; run >= 4 chains before trusting the intervals")
    for name, row in rows.items():
        if row.get("fixed") or not np.isfinite(row["ess_bulk"]):
            continue
        if np.isfinite(row["r_hat"]) and row["r_hat"] > RHAT_MAX:
            warn.append(f"{name}: R-hat {row['r_hat']:.3f} > {RHAT_MAX}: chains disagree, not converged")
        ess_min = ESS_PER_CHAIN_MIN * n_chains
        for kind in ("bulk", "tail"):
            if row[f"ess_{kind}"] < ess_min:
                warn.append(f"{name}: {kind} ESS {row[f'ess_{kind}']:.0f} < {ess_min} (100 per chain): "
                            "intervals and MCSE unreliable, draw more samples")
    if stats is not None and "tree_depth" in stats:
        max_depth = _max_tree_depth(idata)
        if max_depth is not None:
            # tree_depth = d for a tree of 2^d - 1 steps: a saturated tree has depth == max_depth
            frac = float(np.mean(np.asarray(stats["tree_depth"]) >= max_depth))
            if frac > 0.01:
                warn.append(f"{frac:.1%} of transitions hit the maximum tree depth {max_depth}: poor preconditioning")
    if stats is not None and "acceptance_rate" in stats:
        acc = np.asarray(stats["acceptance_rate"], float).reshape(n_chains, -1).mean(axis=1)
        low = [i for i, a in enumerate(acc) if a < ACCEPT_MIN]
        if low:
            warn.append(f"mean acceptance < {ACCEPT_MIN} in chain(s) {low} "
                        f"({', '.join(f'{acc[i]:.2f}' for i in low)}): the chain barely moves (longer warmup)")
    if stats is not None and "energy" in stats:
        try:
            bfmi = np.atleast_1d(az.bfmi(idata))
        except (ValueError, TypeError):  # pragma: no cover - too few draws
            bfmi = np.array([])
        low = [i for i, b in enumerate(bfmi) if b < BFMI_MIN]
        if low:
            warn.append(f"E-BFMI < {BFMI_MIN} in chain(s) {low} ({', '.join(f'{bfmi[i]:.2f}' for i in low)}): "
                        "energy poorly explored")
    return warn


def _max_tree_depth(idata):
    raw = idata.posterior.attrs.get("nsmass_sampler")
    if not raw:
        return None
    return int(json.loads(raw).get("max_tree_depth", 10))


def format_table(rows):
    """Fixed-width text table (one row per quantity)."""
    head = f"{'':>9} " + " ".join(f"{c:>11}" for c in COLUMNS)
    lines = [head]
    for name, row in rows.items():
        if row.get("fixed") or not np.isfinite(row["ess_bulk"]):
            label = "(fixed)" if row.get("fixed") else "(STUCK)"
            lines.append(f"{name:>9} {row['mean']:>11.6g} {label:>11}")
            continue
        vals = []
        for c in COLUMNS:
            v = row[c]
            vals.append(f"{v:>11.0f}" if c.startswith("ess") else (f"{v:>11.3f}" if c == "r_hat" else f"{v:>11.5g}"))
        lines.append(f"{name:>9} " + " ".join(vals))
    return "\n".join(lines)
