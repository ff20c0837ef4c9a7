"""Best fit, errors, beta rules, Monte-Carlo campaigns (seeding, checkpoint/resume)."""

import numpy as np
import pytest

from nsmass.observation.exposure import ImageData
from nsmass.errors import InputError, MemoryBudgetError
from nsmass.inference.beta import evidence_beta, refregier_beta
from nsmass.inference.fit import LensLikelihood
from nsmass.inference.montecarlo import CampaignSpec, run_campaign, summarise
from nsmass.model.pixels import PixelGrid
from nsmass.model.shapelets import ShapeletBasis
from nsmass.model.simulate import SimulationConfig, mean_counts, simulate

SMALL = dict(grid=PixelGrid(31, 31, 0.004), photons=3e6, lens_pix=(2.5, -2.5))
SMALL_BASIS = ShapeletBasis(0.02, 8)


def noise_free(theta_e=0.005, **kw):
    cfg = SimulationConfig(theta_e=theta_e, **{**SMALL, **kw})
    mu = np.asarray(mean_counts(cfg))
    return ImageData(mu, mu + cfg.sky_per_pixel, cfg.grid.pixscale), cfg


def test_noise_free_best_fit_recovers_truth():
    data, cfg = noise_free(0.006)
    lk = LensLikelihood(data, SMALL_BASIS, cfg.lens_pix)
    r = lk.best_fit(0.001, 0.012)
    # only the shapelet truncation biases a noise-free fit: < 1 % here
    assert r.theta_e == pytest.approx(0.006, rel=0.01)
    # near-quadratic minimum: curvature error ~ Delta(-2lnL)=1 half-widths
    assert r.sigma_laplace == pytest.approx(0.5 * (r.err_minus + r.err_plus), rel=0.1)
    assert r.dof == 31 * 31 - (81 + 1)


def test_best_fit_is_the_stationary_point_with_the_autodiff_curvature():
    """The grid + Brent minimum is where autodiff's d(-2lnL)/dtheta_E vanishes (its Newton
    step < 1e-4 sigma) and the stencil's curvature error is autodiff's second derivative's
    to 0.2 %, on a noisy image (the fast path, and a minimum in the grid's first interval);
    a grid of fewer than 3 points is refused."""
    import jax
    import jax.numpy as jnp

    cfg = SimulationConfig(theta_e=0.006, grid=PixelGrid(21, 21, 0.004), photons=2e6, lens_pix=(2.5, -2.5))
    data = ImageData.from_observation(simulate(cfg, 4))
    lk = LensLikelihood(data, ShapeletBasis(0.015, 5), cfg.lens_pix, theta_e_max=0.012)
    g = jax.jit(jax.grad(lk.neg2lnl_fn))
    h = jax.jit(jax.grad(jax.grad(lk.neg2lnl_fn)))
    for lo, hi, n_grid in ((0.001, 0.012, 24), (0.9 * 0.006, 0.012, 5)):
        r = lk.best_fit(lo, hi, n_grid=n_grid)
        gt, ht = float(g(jnp.asarray(r.theta_e))), float(h(jnp.asarray(r.theta_e)))
        assert abs(gt / ht) < 1e-4 * r.sigma_laplace, (r, gt, ht)
        assert r.sigma_laplace == pytest.approx(np.sqrt(2 / ht), rel=2e-3)
        assert r.neg2lnl == pytest.approx(float(lk.neg2lnl_fn(jnp.asarray(r.theta_e))), rel=1e-12)
    with pytest.raises(InputError, match="needs >= 3 points"):
        lk.best_fit(0.001, 0.012, n_grid=2)


def test_refregier_rule_paper_value():
    assert refregier_beta(0.004, 0.284) == pytest.approx(np.sqrt(0.004 * 0.284))  # 0.0337"
    assert refregier_beta(0.004, 0.284, sig=1) == 0.03  # the paper's "beta = 0.03''"


def _evidence_numpy(data, beta, n_max, lens_pix, theta_e, cond=False):
    """-2 ln L at one beta (flat coefficient prior), up to a beta-independent constant, in
    plain numpy: the lens equation, orthonormal Hermite functions by their recurrence, a
    dense normal matrix -- none of nsmass's design, shapelet or marginal code."""
    x, y = (v.ravel() for v in data.grid.coordinates())
    zx, zy = data.grid.pix_to_arcsec(*lens_pix)
    dx, dy = x - zx, y - zy
    r2 = dx * dx + dy * dy
    px, py = x - theta_e**2 * dx / r2, y - theta_e**2 * dy / r2

    def herm(u):
        h = [np.pi**-0.25 * np.exp(-0.5 * u * u)]
        h.append(np.sqrt(2.0) * u * h[0])
        for n in range(1, n_max):
            h.append(np.sqrt(2.0 / (n + 1)) * u * h[n] - np.sqrt(n / (n + 1)) * h[n - 1])
        return np.array(h[: n_max + 1])

    hx, hy = herm(px / beta), herm(py / beta)
    L = (hx[:, None, :] * hy[None, :, :]).reshape(-1, x.size).T / beta  # orthonormal on the plane
    w, d = data.weights.ravel(), data.clean_image.ravel()
    A = L.T @ (L * w[:, None])
    c = np.linalg.cholesky(A)
    u = np.linalg.solve(c, L.T @ (w * d))
    value = float(np.sum(w * d * d) - u @ u + 2 * np.sum(np.log(np.diag(c))))
    # cond: also the condition number of A, which bounds how far two correct solves in
    # double precision can disagree
    return (value, float(np.linalg.cond(A))) if cond else value


def test_evidence_beta_is_the_scan_maximum():
    data, cfg = noise_free(0.005)
    best, tried = evidence_beta(data, cfg.lens_pix, 0.005, n_max=8, bounds=(0.01, 0.05), xatol=1e-3)
    assert len(tried) >= 5
    # every tried value is the numpy evidence plus one beta-independent constant, to what
    # double precision allows: a backward-stable Cholesky perturbs A by ~ K eps |A|, which
    # moves ln det A by up to K kappa(A) eps -- 1e-14 where A is well conditioned, ~1 at the
    # upper bound (81 functions wider than the 0.12" field: kappa ~ 1e14)
    ref = [_evidence_numpy(data, bb, 8, cfg.lens_pix, 0.005, cond=True) for bb, _ in tried]
    off = np.array([v - r[0] for (_, v), r in zip(tried, ref)])
    bound = np.array([81 * r[1] * np.finfo(float).eps + 1e-9 for r in ref])
    assert np.all(np.abs(off - off[0]) < bound + bound[0]), np.c_[off - off[0], bound]
    assert np.all(np.abs(off[np.array([b for b, _ in tried]) < 0.035] - off[0]) < 1e-6)
    # and the answer is at least as good as a fine grid of the numpy evidence
    grid = [_evidence_numpy(data, b, 8, cfg.lens_pix, 0.005) for b in np.geomspace(0.01, 0.05, 41)]
    assert _evidence_numpy(data, best, 8, cfg.lens_pix, 0.005) <= min(grid) + 0.5


def test_evidence_beta_through_a_psf_matches_the_psf_likelihood():
    """The beta search carries the PSF: its -2 ln L at each tried beta equals the PSF-aware
    LensLikelihood's (another code path to the same model), and its answer is the minimum of
    a grid of those."""
    from nsmass.model.instrument import Instrument
    from nsmass.model.psf import PSF

    g = PixelGrid(21, 21, 0.004)
    cfg = SimulationConfig(theta_e=0.008, lens_pix=(2.5, -2.5), grid=g, photons=3e6, supersample=5)
    data = ImageData.from_observation(simulate(cfg, 4, psf=lambda s: PSF.airy(30.0, 1.25, s)))
    inst = Instrument(g, PSF.airy(30.0, 1.25, 0.002))
    best, tried = evidence_beta(data, cfg.lens_pix, 0.008, n_max=5, bounds=(0.008, 0.04), instrument=inst)

    def lk(b):
        return float(LensLikelihood(data, ShapeletBasis(b, 5), cfg.lens_pix, method="direct", instrument=inst)
                     .evaluate(0.008).neg2lnl)

    for b, v in tried[:: max(1, len(tried) // 3)]:
        assert v == pytest.approx(lk(b), abs=1e-6)
    assert lk(best) <= min(lk(b) for b in np.geomspace(0.008, 0.04, 5)) + 0.5  # each beta: one compilation


def test_mc_matches_curvature_and_is_seeded(tmp_path):
    spec = CampaignSpec(sim=SimulationConfig(theta_e=0.006, **SMALL), basis=SMALL_BASIS, bracket=(0.003, 0.009),
                        variance="model", seed=11)
    full = run_campaign(spec, 24, batch=8, progress=False)
    # independent check: the scatter of best fits vs the curvature error of one fit
    sig = np.median(np.sqrt(2 / full.curvature))
    s = full.summary()
    assert s["std"] == pytest.approx(sig, rel=0.45)  # 24 draws: std known to ~15 %, 3 sigma
    assert s["median"] == pytest.approx(0.006, abs=3 * sig)
    # resume: 10 done and checkpointed, then 24 -> identical to the uninterrupted run
    ck = tmp_path / "mc.npz"
    run_campaign(spec, 10, checkpoint=ck, batch=4, progress=False)
    resumed = run_campaign(spec, 24, checkpoint=ck, batch=8, progress=False)
    np.testing.assert_allclose(resumed.best, full.best, rtol=1e-10)
    other = CampaignSpec(sim=spec.sim, basis=SMALL_BASIS, bracket=(0.003, 0.009), variance="model", seed=12)
    with pytest.raises(InputError, match="different campaign"):
        run_campaign(other, 24, checkpoint=ck, progress=False)


def test_summary_percentiles():
    s = summarise(np.arange(101, dtype=float))
    assert (s["median"], s["err_minus"], s["err_plus"], s["n"]) == (50.0, 34.0, 34.0, 101)


def test_lens_and_budget_errors(monkeypatch):
    data, cfg = noise_free()
    with pytest.raises(InputError, match="outside"):
        LensLikelihood(data, SMALL_BASIS, (20.0, 0.5))
    with pytest.raises(InputError, match="pixel centre"):
        LensLikelihood(data, SMALL_BASIS, (2.0, -3.0))
    lk = LensLikelihood(data, SMALL_BASIS, cfg.lens_pix)
    with pytest.raises(InputError, match="theta_E must be > 0"):
        lk.evaluate(0.0)
    with pytest.raises(InputError, match="theta_E must be > 0"):
        lk.scan([0.001, -0.002])
    monkeypatch.setenv("NSMASS_MEMORY_BUDGET", "1e6")
    with pytest.raises(MemoryBudgetError, match="n_max=21"):
        LensLikelihood(data, ShapeletBasis(0.03, 21), cfg.lens_pix, method="direct")


@pytest.mark.parametrize("kw,match", [({"objective": "chi3"}, "objective"), ({"around": "data"}, "around"),
                                      ({"variance": "raw"}, "variance"), ({"bracket": (0.01, 0.002)}, "bracket")])
def test_campaign_spec_rejects_bad_options(kw, match):
    with pytest.raises(InputError, match=match):
        CampaignSpec(**kw)


def test_profile_and_marginal_objectives_agree_on_the_same_realisation():
    """On one noisy realisation the profile (chi^2 only) and the marginal objective differ
    by the ln det C^-1 term, which varies little with theta_E: their minima agree to
    better than half the curvature error (the paper-reading study relies on this)."""
    from nsmass.inference.montecarlo import _make_batch_fn
    import jax

    base = dict(sim=SimulationConfig(theta_e=0.006, **SMALL), basis=SMALL_BASIS, bracket=(0.003, 0.009),
                variance="model")
    keys = jax.numpy.stack([jax.random.PRNGKey(0)])
    t_m = float(_make_batch_fn(CampaignSpec(**base))(keys)[0][0])
    t_p = float(_make_batch_fn(CampaignSpec(**base, objective="profile"))(keys)[0][0])
    sig = float(np.sqrt(2 / _make_batch_fn(CampaignSpec(**base))(keys)[2][0]))
    assert abs(t_m - t_p) < 0.5 * sig


def test_auto_method_takes_the_path_that_fits_and_refuses_only_when_none_does():
    """``method="auto"``: the fast series when it fits and its near disc is small; the
    dense path when the fast one would not fit the budget or would be exact on most of the
    field; whichever fits; an error naming the knobs only when neither fits."""
    from nsmass.errors import MemoryBudgetError
    from nsmass.inference.fit import NEAR_FRACTION_MAX, choose_method, near_count, path_bytes

    grid = PixelGrid(71, 71, 0.004)
    paper = ShapeletBasis(0.03, 21)
    assert near_count(grid, 0.01, paper) / grid.npix < NEAR_FRACTION_MAX
    assert choose_method(grid, paper, 0.01)[0] == "fast"
    fine = ShapeletBasis(0.015, 22, "triangular")
    assert near_count(grid, 0.016, fine) / grid.npix > NEAR_FRACTION_MAX
    assert choose_method(grid, fine, 0.016)[0] == "direct"
    fast, direct = (path_bytes(grid, paper, m, 0.01) for m in ("fast", "direct"))
    assert fast < direct
    assert choose_method(grid, paper, 0.01, budget=(fast + direct) // 2)[0] == "fast"
    f_fine, d_fine = (path_bytes(grid, fine, m, 0.016) for m in ("fast", "direct"))
    lo, hi = sorted((f_fine, d_fine))
    m, why = choose_method(grid, fine, 0.016, budget=(lo + hi) // 2)
    assert m == ("direct" if d_fine < f_fine else "fast") and "would need" in why
    with pytest.raises(MemoryBudgetError, match="NSMASS_MEMORY_BUDGET"):
        choose_method(grid, paper, 0.01, budget=fast // 2)
    data = ImageData(np.ones(grid.shape), np.ones(grid.shape), 0.004)
    lk = LensLikelihood(data, fine, (2.5, -2.5), method="auto", theta_e_max=0.016)
    assert lk.method == "direct" and "near disc" in lk.method_reason


def _curve_fit(curve):
    """A :class:`~nsmass.inference.fit.ThetaFit` whose -2 ln L is the numpy function ``curve``
    (chi^2 = -2 ln L, 100 dof): the best fit's search and errors on a known curve."""
    from collections import namedtuple

    from nsmass.inference.fit import ThetaFit

    Result = namedtuple("Result", "neg2lnl chi2 rcond")

    class Curve(ThetaFit):
        dof = 100.0
        prior = None

        def _f(self, t):
            return float(curve(float(t)))

        def _fn(self, t):
            return Result(self._f(t), self._f(t), 1.0)

        def _ensure_range(self, theta, grow=1.0):
            pass

        def _check(self, rcond):
            pass

    return Curve()


def test_best_fit_finds_a_narrow_well_below_the_grids_lowest_point():
    """A -2 ln L whose deepest minimum is a well narrower than the grid step, below an end point
    that is the grid's lowest (what the evidence's fine bases gave on real galaxies; the search
    about the lowest point alone ran such fits to the range's end): the best fit and its
    Delta = 1 errors are those of a brute-force evaluation on 2e6 points."""
    from nsmass.inference.fit import grid_basins

    t0, depth, width = 0.01002, 700.0, 4e-4

    def curve(t):
        t = np.asarray(t, float)
        return 80.0 * (t - 0.002) / 0.016 + 600.0 * np.sin(np.pi * (t - 0.002) / 0.016) ** 2 \
            - depth * np.exp(-0.5 * ((t - t0) / width) ** 2)

    lo, hi = 0.002, 0.018
    grid = np.linspace(lo, hi, 12)
    vals = curve(grid)
    assert np.argmin(vals) == 0 and len(grid_basins(vals)) >= 2  # the end is the grid's lowest; a second basin
    fit = _curve_fit(curve).best_fit(lo, hi, n_grid=12)
    fine = np.linspace(lo, hi, 2_000_001)
    f = curve(fine)
    k = int(np.argmin(f))
    assert fit.theta_e == pytest.approx(fine[k], abs=2 * (fine[1] - fine[0]))
    inside = np.flatnonzero(f - f[k] <= 1.0)
    assert fit.err_minus == pytest.approx(fine[k] - fine[inside[0]], rel=1e-3)
    assert fit.err_plus == pytest.approx(fine[inside[-1]] - fine[k], rel=1e-3)


@pytest.mark.parametrize("end", ["lower", "upper"])
def test_a_fit_at_an_end_of_the_range_reports_the_one_sided_95_limit(end):
    """A -2 ln L whose minimum lies beyond an end of the range (a lensing signal too weak to
    measure, or one beyond the range searched): the fit sits at that end, says so, and reports
    the one-sided 95 % limit where -2 ln L has risen chi2_1's 90th percentile (2.7055, scipy)
    above the end's value -- against a brute-force search of the same curve on 2e6 points."""
    from scipy.stats import chi2

    t0 = 0.001 if end == "lower" else 0.021  # the minimum, outside [lo, hi]

    def curve(t):
        u = (np.asarray(t, float) - t0) / 0.003
        return 40.0 + u**2 + 0.1 * u**3 * np.sign(u)

    lo, hi = 0.002, 0.018
    fit = _curve_fit(curve).best_fit(lo, hi, n_grid=12)
    kind = "upper" if end == "lower" else "lower"  # at the range's lower end theta_E is bounded above
    assert fit.at_edge and fit.limit95[0] == kind
    edge = lo if end == "lower" else hi
    fine = np.linspace(edge, hi if end == "lower" else lo, 2_000_001)
    rise = curve(fine) - curve(edge)
    want = fine[np.argmax(rise >= chi2.ppf(0.90, 1))]
    assert fit.limit95[1] == pytest.approx(want, abs=1e-3 * 0.003)
    assert fit.to_dict()["limit95"] == {"kind": kind, "theta_e": fit.limit95[1]}
    assert any("95 %, one-sided" in p for p in fit.problems())


def test_the_dense_path_keeps_its_normal_equations_across_priors_not_across_images(monkeypatch):
    """The dense path keeps ``(A, P, d'Wd)`` by geometry, image and theta_E: a likelihood with
    another prior solves them again without a build, and every value equals the marginal
    computed from the dense design directly; another image of the same geometry builds its own."""
    from dataclasses import replace

    import jax.numpy as jnp

    from nsmass.inference import normals
    from nsmass.inference.marginal import marginal_likelihood

    monkeypatch.setattr(normals, "NORMALS", normals.NormalCache(normals.NORMAL_CACHE_BYTES))
    data, cfg = noise_free(0.006)
    s1, s2 = np.full(SMALL_BASIS.size, 30.0), np.geomspace(300.0, 1.0, SMALL_BASIS.size)

    def direct(d, sigma):
        lk = LensLikelihood(d, SMALL_BASIS, cfg.lens_pix, method="direct", prior_sigma=sigma)
        ref = marginal_likelihood(jnp.asarray(lk._dense_design(0.006)), jnp.asarray(d.clean_image.ravel()),
                                  jnp.asarray(d.weights.ravel()), jnp.asarray(sigma ** -2.0))
        return lk.evaluate(0.006), ref

    for d, sigma, stored in ((data, s1, 1), (data, s2, 1), (replace(data, image=1.01 * data.image), s2, 2)):
        r, ref = direct(d, sigma)
        assert len(normals.NORMALS) == stored
        assert float(r.neg2lnl) == pytest.approx(float(ref.neg2lnl), rel=1e-12)
        np.testing.assert_allclose(np.asarray(r.coef), np.asarray(ref.coef), rtol=1e-9, atol=1e-9 * float(
            np.max(np.abs(ref.coef))))


def test_the_normal_cache_drops_the_least_recently_used_beyond_its_bytes():
    from nsmass.inference.normals import NormalCache

    entry = (np.zeros((10, 10)), np.zeros(10), np.zeros(()))  # 888 bytes
    c = NormalCache(2 * 888)
    for k in ("a", "b", "a", "c"):  # "a" used again after "b": "b" goes first
        c.get(k, lambda: entry)
    assert c.keys() == ["a", "c"] and c.nbytes == 2 * 888
    big = (np.zeros((20, 20)),)
    assert c.get("big", lambda: big) is big and "big" not in c  # larger than the whole cache: not kept


def test_refining_the_prior_from_the_likelihoods_normal_equations_builds_nothing_new():
    """``refine_choice(..., likelihood=lk)`` takes the fit's normal equations at theta_E and
    chooses the same prior as from a build of its own (the evidence's normal_at_beta)."""
    from nsmass.inference.source import SourceChoice, refine_choice
    from nsmass.model.source_prior import OrderPrior

    data, cfg = noise_free(0.006)
    prior = OrderPrior(30.0, 1.0)
    ch = SourceChoice(SMALL_BASIS, prior, 0.0, 0.005)
    lk = LensLikelihood(data, SMALL_BASIS, cfg.lens_pix, method="direct", prior_sigma=prior.sigma(SMALL_BASIS))
    own, moved_own = refine_choice(ch, data, cfg.lens_pix, 0.006)
    via, moved_via = refine_choice(ch, data, cfg.lens_pix, 0.006, likelihood=lk)
    assert moved_own == moved_via
    assert via.prior.amplitude == pytest.approx(own.prior.amplitude, rel=1e-6)
    assert via.prior.decay == pytest.approx(own.prior.decay, abs=1e-6)
    assert via.neg2lnz == pytest.approx(own.neg2lnz, abs=1e-6)
    with pytest.raises(InputError, match="likelihood given to refine_choice"):
        refine_choice(ch, data, cfg.lens_pix, 0.006, likelihood=lk, lens_light="point")


def test_builds_side_by_side_give_the_numbers_one_after_another_give(monkeypatch):
    """The dense path's scan, best fit and misfit with two builds at a time (inference.parallel)
    equal those made one at a time, bit for bit."""
    import nsmass.inference.fit as fit
    from nsmass.inference import normals

    data, cfg = noise_free(0.006, photons=1e6)
    out = {}
    for workers in (1, 2):
        monkeypatch.setattr(fit, "build_workers", lambda *a, w=workers, **k: w)
        monkeypatch.setattr(normals, "NORMALS", normals.NormalCache(normals.NORMAL_CACHE_BYTES))  # build again
        lk = LensLikelihood(data, SMALL_BASIS, cfg.lens_pix, method="direct",
                            prior_sigma=np.full(SMALL_BASIS.size, 50.0))
        assert lk._workers() == workers
        grid = np.linspace(0.002, 0.01, 11)
        n2, c2 = lk.scan(grid)
        r = lk.best_fit(0.002, 0.01, grid=(grid, n2))
        m = lk.misfit(r)
        out[workers] = (n2, c2, (r.theta_e, r.err_minus, r.err_plus, r.sigma_laplace, r.neg2lnl), m["chi2"], m["npix"])
    (a, b), (c, d) = out[1][:2], out[2][:2]
    assert np.array_equal(a, c) and np.array_equal(b, d)
    assert out[1][2:] == out[2][2:]


def test_map_builds_keeps_the_order_and_raises():
    from nsmass.inference.parallel import build_workers, map_builds

    assert map_builds(lambda x: x * x, range(7), 2) == [x * x for x in range(7)]
    assert build_workers(need=10, budget=15) == 1 and build_workers(need=10, budget=None) >= 1

    def bad(x):
        if x == 3:
            raise InputError("three")
        return x

    with pytest.raises(InputError, match="three"):
        map_builds(bad, range(5), 2)


def test_side_by_side_keeps_the_order_runs_at_once_and_raises():
    import threading
    from functools import partial

    from nsmass.inference.parallel import side_by_side

    both = threading.Barrier(2, timeout=10)  # passes only if the two calls run at the same time

    def meet(x):
        both.wait()
        return x

    assert side_by_side([partial(meet, 1), partial(meet, 2)], 2) == [1, 2]
    assert side_by_side([partial(pow, 2, k) for k in range(5)], 1) == [1, 2, 4, 8, 16]

    def bad():
        raise InputError("side")

    with pytest.raises(InputError, match="side"):
        side_by_side([lambda: 1, bad], 2)


def test_a_refit_with_a_new_prior_starts_from_the_kept_normal_equations():
    """A dense fit made again with another prior (the source model's prior refitted at theta_E):
    its search starts from the theta_E whose normal equations are kept (a solve each, no build):
    one or two new builds where a fresh search takes four or more, and the same best fit and
    errors as that fresh search (the cache emptied first) to 1e-3 sigma; a full fit after a
    located one takes the located one's steps."""
    from nsmass.inference import normals

    cfg = SimulationConfig(theta_e=0.006, grid=PixelGrid(21, 21, 0.004), photons=2e6, lens_pix=(2.5, -2.5))
    data = ImageData.from_observation(simulate(cfg, 2))  # (seed 2: a full fit's replay once took a step more)
    basis = ShapeletBasis(0.015, 6)

    def lk(sigma):
        return LensLikelihood(data, basis, cfg.lens_pix, prior_sigma=sigma, method="direct", theta_e_max=0.012)

    normals.NORMALS.clear()
    lk(40.0).best_fit(0.002, 0.012, locate=True)
    before = len(normals.NORMALS)
    refit = lk(80.0)
    t_refit = refit.best_fit(0.002, 0.012, locate=True)
    reused = len(normals.NORMALS) - before
    r = refit.best_fit(0.002, 0.012)
    normals.NORMALS.clear()
    fresh = lk(80.0)
    t_fresh = fresh.best_fit(0.002, 0.012, n_grid=24, locate=True)
    searched = len(normals.NORMALS) - 24
    f = fresh.best_fit(0.002, 0.012)
    # the full fit after a located one takes the located one's steps (its theta_E, no new search):
    # locating first costs no build more than fitting alone
    located = len(normals.NORMALS)
    normals.NORMALS.clear()
    alone = lk(80.0).best_fit(0.002, 0.012)
    assert (r.theta_e, f.theta_e, alone.theta_e) == (t_refit, t_fresh, t_fresh)
    assert len(normals.NORMALS) == located
    assert reused <= 2 < 4 <= searched, (reused, searched)
    assert r.theta_e == pytest.approx(f.theta_e, abs=1e-3 * f.sigma_laplace)
    for a, b in ((r.err_minus, f.err_minus), (r.err_plus, f.err_plus), (r.sigma_laplace, f.sigma_laplace)):
        assert a == pytest.approx(b, rel=1e-3)


def test_chi2_rules_fire_on_either_side_at_three_sigma():
    """The whole image's chi^2 rule, both tails, at scipy's chi^2 quantiles of -/+3.1 and 2.9
    Gaussian sigma (issue 45: a constant image fitted at reduced chi^2 0.014 was not flagged)."""
    from scipy.stats import chi2 as chi2_dist, norm

    from nsmass.inference.fit import chi2_problems

    dof = 1500.0
    at = lambda z: float(chi2_dist.ppf(norm.cdf(z), dof))  # noqa: E731
    assert chi2_problems(at(3.1), dof, "advice") and "advice" in chi2_problems(at(3.1), dof, "advice")[0]
    assert "VARIANCE" in chi2_problems(at(-3.1), dof, "advice")[0]
    assert chi2_problems(at(2.9), dof, "x") == [] and chi2_problems(at(-2.9), dof, "x") == []
    assert "immeasurably far below" in chi2_problems(1e-9, dof, "x")[0]
