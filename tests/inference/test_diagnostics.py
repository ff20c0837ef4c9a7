"""Summary numbers against direct numpy computations, and the warnings a bad run must raise."""

import json

import arviz as az
import numpy as np
import pytest

from nsmass.inference.diagnostics import format_table, summarize
from nsmass.inference.posterior import tree_depth

FIXED_LENS = {"lens": {"x_pix": 2.5, "y_pix": -2.5, "sigma_pix": 0.0}, "sky": 100.0}


def _idata(post, diverging=None, tree_depth=None, energy=None, max_tree_depth=10, spec=FIXED_LENS, accept=None):
    stats = {}
    shape = next(iter(post.values())).shape
    stats["diverging"] = np.zeros(shape, bool) if diverging is None else diverging
    if tree_depth is not None:
        stats["tree_depth"] = tree_depth
    if energy is not None:
        stats["energy"] = energy
    if accept is not None:
        stats["acceptance_rate"] = accept
    idata = az.from_dict(posterior=post, sample_stats=stats)
    idata.posterior.attrs["nsmass_sampler"] = json.dumps({"max_tree_depth": max_tree_depth})
    idata.posterior.attrs["nsmass_spec"] = json.dumps(spec)
    return idata


def test_good_chains_give_iid_numbers_and_no_warning():
    rng = np.random.default_rng(0)
    t = rng.normal(0.005, 0.0002, (4, 1000))
    d = rng.normal(160.0, 16.0, (4, 1000))
    energy = rng.normal(0, 1, (4, 1000))  # independent energies: E-BFMI ~ 2
    idata = _idata({"theta_e": t, "distance": d, "lens_x": np.full((4, 1000), 2.5)}, energy=energy)
    rows, warns = summarize(idata)
    assert warns == []
    r = rows["theta_e"]
    assert r["mean"] == pytest.approx(t.mean(), rel=1e-12)
    assert r["sd"] == pytest.approx(t.std(ddof=1), rel=1e-12)
    # iid draws: ESS ~ N, MCSE of the mean ~ sd/sqrt(N), MCSE of the sd ~ sd/sqrt(2N)
    assert 3000 < r["ess_bulk"] < 5000
    assert r["mcse_mean"] == pytest.approx(t.std() / np.sqrt(4000), rel=0.15)
    assert r["mcse_sd"] == pytest.approx(t.std() / np.sqrt(2 * 4000), rel=0.15)
    assert r["hdi_16%"] == pytest.approx(np.percentile(t, 16), abs=0.05 * t.std())
    assert r["hdi_97.5%"] == pytest.approx(np.percentile(t, 97.5), abs=0.1 * t.std())
    assert r["r_hat"] < 1.01
    assert rows["lens_x"]["fixed"] and rows["lens_x"]["mean"] == 2.5
    assert "(fixed)" in format_table(rows)


def test_chains_that_disagree_divergences_and_saturated_trees_are_reported():
    rng = np.random.default_rng(1)
    t = rng.normal(0.005, 0.0002, (4, 500))
    t[2] += 0.001  # one chain stuck elsewhere
    div = np.zeros((4, 500), bool)
    div[1, :7] = True
    # what a saturated tree records: 2^10 - 1 leapfrog steps -> depth 10 = max_tree_depth
    steps = np.full((4, 500), 2**4 - 1)
    steps[0, :100] = 2**10 - 1
    depth = tree_depth(steps)
    assert depth.max() == 10
    rows, warns = summarize(_idata({"theta_e": t}, diverging=div, tree_depth=depth))
    text = "\n".join(warns)
    assert rows["theta_e"]["r_hat"] > 1.1
    assert "R-hat" in text and "not converged" in text
    assert "7 divergent transitions" in text
    assert "maximum tree depth" in text


def test_sticky_chain_low_ess_and_single_chain_warn():
    rng = np.random.default_rng(2)
    ar = np.zeros((1, 400))
    for i in range(1, 400):
        ar[0, i] = 0.995 * ar[0, i - 1] + rng.normal()
    rows, warns = summarize(_idata({"theta_e": 0.005 + 1e-5 * ar}))
    text = "\n".join(warns)
    assert "only one chain" in text
    assert "bulk ESS" in text
    assert np.isnan(rows["theta_e"]["r_hat"])


def test_low_bfmi_is_reported():
    rng = np.random.default_rng(3)
    # energy as a slow random walk: E-BFMI = E[dE^2]/Var(E) << 0.3
    energy = np.cumsum(rng.normal(0, 1, (2, 1000)), axis=1)
    _, warns = summarize(_idata({"theta_e": rng.normal(0.005, 1e-4, (2, 1000))}, energy=energy))
    assert any("E-BFMI" in w for w in warns)


def test_tree_depth_of_numpyro_step_counts():
    # a full tree of depth d takes 2^d - 1 leapfrog steps; an early U-turn fewer
    for d in range(1, 12):
        assert int(tree_depth(2**d - 1)) == d
    assert int(tree_depth(2**5)) == 6 and int(tree_depth(1)) == 1


def test_a_chain_that_never_moved_is_stuck_not_fixed():
    rng = np.random.default_rng(4)
    post = {"theta_e": np.full((2, 300), 0.005), "mass": np.full((2, 300), 1.4),
            "lens_x": np.full((2, 300), 2.5), "distance": rng.normal(160, 10, (2, 300))}
    rows, warns = summarize(_idata(post, accept=np.full((2, 300), 0.01)))
    text = "\n".join(warns)
    assert not rows["theta_e"]["fixed"] and not rows["mass"]["fixed"]
    assert rows["lens_x"]["fixed"]  # the model holds it fixed (sigma_pix = 0)
    assert "theta_e is sampled but never changed" in text and "mass is sampled" in text
    assert "mean acceptance" in text
    table = format_table(rows)
    assert "(STUCK)" in table and "(fixed)" in table
    # with a free lens in the specification, a constant lens_x is stuck too
    free = {"lens": {"sigma_pix": 0.2}, "sky": 100.0}
    _, warns = summarize(_idata({"theta_e": rng.normal(0.005, 1e-4, (2, 300)), "lens_x": np.full((2, 300), 2.5)},
                                spec=free))
    assert any("lens_x is sampled but never changed" in w for w in warns)


def _ppc_idata(y, rep, mu, variance, sky):
    import json as _json

    n_chain, n_draw = rep.shape[:2]
    idata = az.from_dict(posterior={"theta_e": np.full((n_chain, n_draw), 0.01)},
                         posterior_predictive={"counts": rep, "model_image": np.broadcast_to(mu, rep.shape)},
                         observed_data={"counts": y}, constant_data={"variance": variance,
                                                                     "mask": np.zeros(y.shape, np.int8)},
                         dims={"counts": ["y", "x"], "model_image": ["y", "x"], "variance": ["y", "x"],
                               "mask": ["y", "x"]})
    idata.posterior.attrs["nsmass_spec"] = _json.dumps({"sky": sky})
    return idata


def test_ppc_pvalue_is_the_chi2_tail_for_a_fixed_gaussian_model():
    """Replicates drawn from a fixed Gaussian model: T_rep is chi^2 with N = 100 dof, so the
    p-value must be scipy's chi^2 tail at T_obs, within 3 binomial standard errors of the
    4000 draws; an observed image with a bump the model lacks gets p = 0."""
    from scipy.stats import chi2

    from nsmass.inference.diagnostics import ppc_pvalue

    rng = np.random.default_rng(5)
    mu, sky, var = rng.uniform(10, 50, (10, 10)), 100.0, np.full((10, 10), 4.0)
    rep = mu + sky + 2.0 * rng.standard_normal((4, 1000, 10, 10))
    y = mu + sky + 2.0 * rng.standard_normal((10, 10))
    t_obs = np.sum((y - mu - sky) ** 2 / var)
    exact = chi2.sf(t_obs, 100)
    p = ppc_pvalue(_ppc_idata(y, rep, mu, var, sky))
    assert abs(p - exact) < 3 * np.sqrt(exact * (1 - exact) / 4000) + 1e-3
    y_bad = y.copy()
    y_bad[4:6, 4:6] += 15.0
    assert ppc_pvalue(_ppc_idata(y_bad, rep, mu, var, sky)) == 0.0
