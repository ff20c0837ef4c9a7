"""The suite's compiler settings compute what XLA's defaults compute.

tests/conftest.py compiles with settings users do not get (-O0 without the expensive LLVM
passes, XLA:CPU's classic emitters, one codegen split) because the suite spends most of its
CPU compiling programs it then runs for milliseconds.  That is only admissible if no number
changes: the same computations run here (the suite's settings) and in a child process with
XLA's and JAX's defaults, and must agree --

* campaign fits (the compiled Monte-Carlo batch: while loops, Cholesky, parabolic steps) of
  the same Poisson images, drawn by numpy: through the PSF's convolved fast series with the
  lens's light and sigma^2 = raw counts at 85,000 sky counts per pixel (the configuration of a
  failure once blamed on these settings), and by the dense design with sigma^2 = model;
* the full NumPyro model's log density and its gradient through the PSF with the lens's light
  (what NUTS integrates);
* a campaign's Poisson draws at 85,000 counts per pixel, which must be identical.

The draws are comparable because nsmass draws with its own float64 sampler
(``nsmass.model.core.poisson``): ``jax.random.poisson`` evaluates its rejection test in float32
(``-lam + k log lam - lgamma(k + 1)``, terms of ~1e6 at these counts), so the rounding of a
different compilation flips some accept/reject decisions, and its loop overwrites earlier
acceptances while any pixel is still rejected: 30 of 1764 of its draws at 85,000 counts
differ between -O0 and the default.

Tolerance: the two compilations may order floating-point sums differently, so values agree to
rounding, not bit for bit: 1e-9 relative (measured: <= 5e-11 on the best fits, <= 2e-12 on
-2 ln L, <= 7e-13 on the log density's gradient), 1e-6 on the campaigns' curvature (a second
difference of -2 ln L over a small step; measured <= 1.1e-8).  A miscompiled fit or gradient
moves them by orders of magnitude more.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

SKY_RATIO_85K = 12.5  # with 3e6 galaxy photons on 21 x 21 pixels: 85,000 sky counts per pixel


def compute():
    """The numbers compared: a dict of float arrays (run in both processes)."""
    import jax
    import jax.numpy as jnp
    from numpyro.infer.util import log_density

    from nsmass.inference.montecarlo import CampaignSpec, _make_batch_fn, poisson_draws
    from nsmass.model.bayes import LensModelSpec, lens_model
    from nsmass.model.pixels import PixelGrid
    from nsmass.model.instrument import Instrument
    from nsmass.model.priors import LensPrior, StrengthPrior
    from nsmass.model.psf import PSF
    from nsmass.model.shapelets import ShapeletBasis
    from nsmass.model.simulate import SimulationConfig, mean_counts

    jax.config.update("jax_enable_x64", True)
    psf = PSF.gaussian(0.008, 0.002)
    specs = {
        "lit_fast_data": CampaignSpec(
            sim=SimulationConfig(theta_e=0.008, grid=PixelGrid(21, 21, 0.004), photons=3e6, sky_ratio=SKY_RATIO_85K,
                                 lens_flux=2e4, supersample=2),
            basis=ShapeletBasis(0.02, 6), bracket=(0.003, 0.013), psf=psf, lens_light="point"),
        "dark_direct_model": CampaignSpec(
            sim=SimulationConfig(theta_e=0.008, grid=PixelGrid(15, 15, 0.004), photons=3e6, supersample=2),
            basis=ShapeletBasis(0.02, 4), bracket=(0.003, 0.013), psf=psf, method="direct", variance="model"),
    }
    out = {}
    for name, spec in specs.items():
        lam = np.round(np.asarray(mean_counts(spec.sim, psf=spec.simulator_psf)) + spec.sim.sky_per_pixel, 3)
        if name == "lit_fast_data":  # nsmass's own draws at 85,000 counts: identical (exact integers)
            keys = jnp.stack([jax.random.fold_in(jax.random.PRNGKey(3), i) for i in range(4)])
            out["draws"] = np.asarray(poisson_draws(keys, jnp.asarray(lam)))
        raws = np.random.default_rng(5).poisson(lam, size=(4,) + lam.shape).astype(float)
        t, f, h, rcond, n_zero = (np.asarray(a) for a in _make_batch_fn(spec).fit_images(raws))
        out.update({f"{name}_theta": t, f"{name}_neg2lnl": f, f"{name}_curvature": h, f"{name}_rcond": rcond})
    grid, basis = PixelGrid(15, 15, 0.004), ShapeletBasis(0.012, 3)
    spec = LensModelSpec(grid, basis, 2000.0, LensPrior(1.5, -1.5, 0.3), StrengthPrior("theta_e", 0.0, 0.02),
                         sky=400.0, instrument=Instrument(grid, psf), lens_light="point", lens_flux_sigma=5e4)
    counts = np.random.default_rng(6).poisson(900.0, grid.shape).astype(float)
    rng = np.random.default_rng(7)
    params = {"coef": jnp.asarray(rng.normal(300.0, 50.0, basis.size)), "theta_e": jnp.asarray(0.006),
              "lens_x": jnp.asarray(1.4), "lens_y": jnp.asarray(-1.6), "lens_flux": jnp.asarray(2e4)}

    def lp(p):
        return log_density(lens_model, (), {"spec": spec, "data": counts}, p)[0]

    value, grad = jax.jit(jax.value_and_grad(lp))(params)
    out["model_logp"] = np.asarray(value)
    out.update({f"model_grad_{k}": np.asarray(v) for k, v in grad.items()})
    return out


CHILD = """
import sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from test_compiler_settings import compute
np.savez(sys.argv[2], **compute())
"""


def test_the_suites_compiler_settings_give_the_default_settings_numbers(tmp_path):
    ours = compute()
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_DISABLE_MOST_OPTIMIZATIONS")}
    run = subprocess.run([sys.executable, "-c", CHILD, str(Path(__file__).parent), str(tmp_path / "default.npz")],
                         env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    with np.load(tmp_path / "default.npz") as z:
        default = {k: z[k] for k in z.files}
    assert set(default) == set(ours)
    np.testing.assert_array_equal(ours["draws"], default["draws"])
    for k in ours:  # the curvature is a second difference of -2 ln L: its rounding is ~1e4 times larger
        np.testing.assert_allclose(ours[k], default[k], rtol=1e-6 if k.endswith("curvature") else 1e-9, atol=0,
                                   err_msg=k)
    for name in ("lit_fast_data", "dark_direct_model"):  # four fits of four different images, inside the bracket
        t = ours[f"{name}_theta"]
        assert np.all((t > 0.003) & (t < 0.013)) and np.ptp(t) > 0, (name, t)
    assert np.isfinite(ours["model_logp"]) and abs(float(ours["model_grad_theta_e"])) > 0
