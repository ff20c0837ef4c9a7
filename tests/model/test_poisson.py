"""nsmass's Poisson sampler against the exact pmf (scipy), at the rates of faint and of
sky-dominated pixels, and the simulator and the model drawing with it.

Each rate: 1e6 draws (2e5 below a mean of 10: Knuth's product of uniforms, no cancellation); the
mean within 4 standard errors of lam, the variance within 4 standard errors of a sample
variance (sqrt(lam (2 lam + 1) / n)), and a chi^2 of 40 equiprobable bins against scipy's pmf
with p > 1e-4.  (jax.random.poisson, float32 inside, fails this check at 85,000 counts:
chi^2 = 125, 124, 134 for 39 dof with three seeds, p < 1e-10 -- the check has the power to
see the defect this sampler exists to avoid; benchmarks/studies/poisson_draws.py measures both.)
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from nsmass.model.core.poisson import poisson

N = 1_000_000
_draw = jax.jit(lambda key, lam: poisson(key, lam))


def binned_chi2(x, lam, bins=40):
    """chi^2 of ``x`` against Poisson(lam) in ~equiprobable bins, its dof and p-value."""
    edges = np.unique(stats.poisson.ppf(np.linspace(0, 1, bins + 1)[1:-1], lam))
    obs = np.bincount(np.searchsorted(edges, x, side="right"), minlength=edges.size + 1)
    p = np.diff(np.r_[0.0, stats.poisson.cdf(edges - 1, lam), 1.0])
    keep = p > 0
    c = float(((obs[keep] - x.size * p[keep]) ** 2 / (x.size * p[keep])).sum())
    dof = int(keep.sum()) - 1
    return c, dof, float(stats.chi2.sf(c, dof))


@pytest.mark.parametrize("lam, n", [(2.5, N // 5), (30.0, N), (85000.0, N)])  # Knuth; the rejection
def test_draws_have_the_poisson_distribution(lam, n):                         # near its lower end; sky-dominated
    x = np.asarray(_draw(jax.random.PRNGKey(int(lam) % 1000 + 1), jnp.full((n,), lam)))
    assert x.dtype == np.float64 and np.all(x == np.round(x)) and x.min() >= 0
    assert abs(x.mean() - lam) < 4 * np.sqrt(lam / n)
    assert abs(x.var() - lam) < 4 * np.sqrt(lam * (2 * lam + 1) / n)  # sd of a sample variance: (mu4 - s^4) / n
    c, dof, p = binned_chi2(x, lam)
    assert p > 1e-4, (lam, c, dof)


def test_an_image_of_rates_and_the_callers():
    """Per-pixel rates (0, small, large) in one call; the simulator and the model's
    predictive draw with it (the same key gives the same image)."""
    from numpyro.infer import Predictive

    from nsmass.model.bayes import Poisson
    from nsmass.model.pixels import PixelGrid
    from nsmass.model.simulate import SimulationConfig, mean_counts, simulate

    lam = jnp.asarray([[0.0, 3.0], [5e4, 2e5]])
    x = np.asarray(_draw(jax.random.PRNGKey(0), jnp.broadcast_to(lam, (20000, 2, 2))))
    assert np.all(x[:, 0, 0] == 0)
    assert np.all(np.abs(x.mean(0) - lam) <= 4 * np.sqrt(lam / x.shape[0]))  # 4 standard errors per pixel
    np.testing.assert_allclose(x.var(0).ravel()[1:], lam.ravel()[1:], rtol=0.05)  # ~5 se of a variance at 2e4 draws
    cfg = SimulationConfig(grid=PixelGrid(11, 11, 0.004), photons=3e6)
    key = jax.random.PRNGKey(4)
    obs = simulate(cfg, key)
    np.testing.assert_array_equal(obs.raw, np.asarray(poisson(key, mean_counts(cfg) + cfg.sky_per_pixel)))
    d = Poisson(jnp.asarray([[4e4, 9e4]]))
    pred = Predictive(lambda: __import__("numpyro").sample("c", d.to_event(2)), num_samples=3)(jax.random.PRNGKey(1))
    assert pred["c"].shape == (3, 1, 2) and float(pred["c"].mean()) == pytest.approx(6.5e4, rel=0.01)
    assert float(d.log_prob(jnp.asarray([[4e4, 9e4]])).sum()) == pytest.approx(
        stats.poisson.logpmf([4e4, 9e4], [4e4, 9e4]).sum(), rel=1e-12)
