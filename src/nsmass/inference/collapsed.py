"""The collapsed model: shapelet coefficients marginalised analytically.

The coefficients enter linearly, so for a Gaussian likelihood (variance map ``sigma^2``;
the paper's choice ``sigma^2 = raw counts`` by default) and the Gaussian coefficient
prior of the full model, ``N(0, coef_sigma^2)``, they integrate out exactly
(:mod:`nsmass.inference.marginal`).  What is left is a density over the non-linear
sites only (``theta_e`` or ``mass``, ``distance``, ``lens_x``/``lens_y``, ``sky``),
added to the NumPyro model as one ``numpyro.factor``::

    ln p(data | theta) = -1/2 [ -2 ln L(theta_E, z, sky) + N ln 2 pi + sum ln sigma^2 ]

Two evaluation paths, chosen automatically:

* lens position fixed: the fast far-field expansion of the foundation (a few ms), with
  the sky, if sampled, entering through ``P(sky) = P[counts] - sky P[1]`` (the
  projection series is linear in the data);
* lens position sampled, no telescope: the far-field series Taylor-expanded in the lens
  offset (:mod:`~nsmass.inference.expansion_free`; 40 ms per gradient at the paper's size
  vs 453 ms for the dense design, ``benchmarks/bench_free_lens.py``), the lens held within
  6 prior sd of the prior centre;
* lens position sampled through a PSF or with the lens's light: the dense design matrix at
  every step (``N_pix x K`` per gradient: slow for the paper's 484 shapelets).
"""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro

from ..errors import InputError
from ..memory import require_memory
from ..model.bayes import sample_lens_parameters
from ..model.design import design_bytes, telescope_design
from ..observation.exposure import ImageData
from .expansion import expansion_marginal, expansion_normal, expansion_terms, projection_series
from .fit import LensLikelihood, prior_precision
from .marginal import (data_constant, gaussian_amplitudes, marginal_likelihood, marginal_neg2lnl, normal_equations,
                       solve_normal)

__all__ = ["CollapsedLikelihood", "collapsed_lens_model", "strength_range", "free_lens_fast", "LENS_TRUNC_SIGMAS"]

# a free lens is held within this many prior sd of the prior centre on the fast path (the
# prior's mass beyond 6 sd in 2-D is exp(-18) ~ 1.5e-8)
LENS_TRUNC_SIGMAS = 6.0
# The dense free-lens path's cost per gradient, measured (benchmarks/bench_free_lens.py,
# benchmarks/results/free_lens.json: 0.54 s for 71 x 71 pixels x 484 shapelets, no PSF),
# scaled by pixels x sub-pixels x shapelets to warn before a run that would take hours.
DENSE_GRAD_S_PER_UNIT = 0.54 / (5041 * 484)
DENSE_WARN_S = 0.05


def _warn_dense_cost(n_pix, n_basis, supersample, inst, light):
    import warnings

    t = DENSE_GRAD_S_PER_UNIT * n_pix * supersample**2 * n_basis
    if t > DENSE_WARN_S:
        why = "through a PSF" if inst is not None else ("with the lens's light" if light is not None
                                                         else "with registration offsets")
        warnings.warn(f"the collapsed model with a free lens {why} rebuilds the {n_pix} x {n_basis} design "
                      f"({supersample}x{supersample} sub-pixels) at every gradient: ~{t:.2g} s each (scaled from "
                      "benchmarks/results/free_lens.json), and NUTS takes ~10^4 gradients; --model full samples "
                      "the coefficients and is the fast route here", UserWarning, stacklevel=3)


def free_lens_fast(spec):
    """Whether a free lens takes the Taylor-expanded series (no PSF, no lens light yet)."""
    return not spec.lens.fixed and spec.instrument is None and spec.lens_light is None


def strength_range(spec, q=5.0):
    """Largest theta_E [arcsec] the prior allows (for the mass parametrisation: the
    largest mass at a distance ``q`` prior sd nearer than the median)."""
    st = spec.strength
    if st.param == "theta_e":
        return float(st.hi)
    from ..units import theta_e_from_mass

    dp = spec.distance
    if dp.kind == "parallax":
        d_lo = 1000.0 / (dp.value + q * dp.error)
    elif dp.kind == "gaussian":
        d_lo = max(dp.value - q * dp.error, 0.05 * dp.value)
    else:
        d_lo = dp.value * np.exp(-q * dp.error)
    return float(theta_e_from_mass(st.hi, d_lo, spec.source_distance_pc))


class CollapsedLikelihood:
    """``(theta_e, zx, zy, sky) -> MarginalResult`` for raw ``counts`` (image + sky).

    ``variance``: the Gaussian noise variance map (default: the raw counts, floored at
    1, as in the paper).  Masked pixels (``spec.mask``) carry zero weight.

    ``theta_max``: the largest theta_E the fast path is built for (default: the prior's).
    The cost of the fast path grows as ``theta_max^4`` (its exact near-field disc), so
    :func:`~nsmass.inference.nuts.sample_posterior` passes ``best fit + 12 sigma``; beyond
    it the density is zero, a truncation at a likelihood ratio below ``e^-70``.

    ``source_shift=True``: the galaxy may move from the basis centre (a frame's sampled
    registration offset, :mod:`nsmass.model.frames`): the dense design, whose normal
    equations then take the shift [arcsec] as a fifth argument.
    """

    def __init__(self, spec, counts, variance=None, *, theta_max=None, budget=None, dense_free=False,
                 source_shift=False):
        counts = np.asarray(counts, float)
        if counts.shape != spec.grid.shape:
            raise InputError(f"counts shape {counts.shape} does not match the grid {spec.grid.shape}")
        var = np.maximum(counts, 1.0) if variance is None else np.asarray(variance, float)
        mask = None if spec.mask is None else np.asarray(spec.mask, bool)
        sky0 = float(spec.sky) if spec.sky_known else float(spec.sky.mean)
        data = ImageData(counts - sky0, var, spec.grid.pixscale, mask)  # validates finiteness / variance
        self.spec = spec
        self.variance = var
        self.constant = data_constant(var, mask)
        self.prior = prior_precision(spec.coef_sigma, spec.basis)
        inst, light = spec.instrument, spec.lens_light
        if light is not None:  # the lens's flux: the full model's Normal(0, lens_flux_sigma) prior
            self.prior = jnp.concatenate([self.prior, jnp.asarray([1.0 / float(spec.lens_flux_sigma) ** 2])])
        self.theta_max = strength_range(spec) if theta_max is None else min(float(theta_max), strength_range(spec))
        counts_c = jnp.asarray(np.where(data.mask, 0.0, counts))
        w = jnp.asarray(data.weights)
        self.fast = spec.lens.fixed and not source_shift
        if self.fast and (inst is not None or light is not None):
            self._lk = LensLikelihood(data, spec.basis, (spec.lens.x, spec.lens.y), prior_sigma=spec.coef_sigma,
                                      theta_e_max=self.theta_max, budget=budget, instrument=inst, lens_light=light,
                                      outside=spec.lens_off_frame)
            fn, normal = self._psf_fast(counts_c, w)
        elif self.fast:
            self._lk = LensLikelihood(data, spec.basis, (spec.lens.x, spec.lens.y), prior_sigma=spec.coef_sigma,
                                      theta_e_max=self.theta_max, budget=budget, outside=spec.lens_off_frame)
            lk = self._lk
            t_counts = expansion_terms(counts_c, w, lk.zx, lk.zy, grid=lk.grid, basis=spec.basis, order=lk.order,
                                       near_idx=lk.near_idx, theta_max=lk.theta_e_max)
            p_one = projection_series(jnp.ones_like(w), w, lk.zx, lk.zy, grid=lk.grid, basis=spec.basis,
                                      order=lk.order, near_idx=tuple(int(i) for i in lk.near_idx))
            near = jnp.asarray(np.asarray(lk.near_idx, int))
            n_near = counts_c.ravel()[near]
            wsum, wn, wnn = jnp.sum(w), jnp.sum(w * counts_c), jnp.sum(w * counts_c * counts_c)
            basis, prior = spec.basis, self.prior

            def at_sky(sky):
                return t_counts._replace(P=t_counts.P - sky * p_one, near_d=n_near - sky,
                                         dWd=wnn - 2.0 * sky * wn + sky * sky * wsum)

            def fn(theta_e, zx, zy, sky):
                return expansion_marginal(at_sky(sky), theta_e, lk.zx, lk.zy, basis, prior)

            def normal(theta_e, zx, zy, sky):
                T = at_sky(sky)
                return expansion_normal(T, theta_e, lk.zx, lk.zy, basis) + (T.dWd,)
        elif free_lens_fast(spec) and not dense_free and not source_shift:  # dense_free: benchmarks, checks
            fn, normal = self._free_fast(counts_c, w, budget)
        else:
            good = np.flatnonzero(~data.mask.ravel())
            need = design_bytes(spec.grid.npix, spec.basis.size)
            if inst is not None:
                need += spec.basis.size * inst.bytes_per_column()
            require_memory(need, f"the collapsed model with a free lens position ({good.size} x {spec.basis.size} "
                                 "design)", "lower n_max or use --model full", budget)
            _warn_dense_cost(good.size, spec.basis.size, 1 if inst is None else inst.supersample, inst, light)
            n_g, w_g = counts_c.ravel()[good], w.ravel()[good]
            basis, prior = spec.basis, self.prior

            def fn(theta_e, zx, zy, sky, shift=(0.0, 0.0)):
                L = telescope_design(spec.grid, basis, zx, zy, theta_e, inst, light, shift)[good]
                return marginal_likelihood(L, n_g - sky, w_g, prior)

            def normal(theta_e, zx, zy, sky, shift=(0.0, 0.0)):
                d = n_g - sky
                return normal_equations(telescope_design(spec.grid, basis, zx, zy, theta_e, inst, light, shift)[good],
                                        d, w_g) + (jnp.sum(w_g * d * d),)

        # jitted: called on its own (tests, the predictive) it is one program, not ~100
        # op-by-op dispatches; inside NUTS it is inlined into the sampler's program
        self._fn = jax.jit(fn)
        self._normal3 = normal  # (A, P, d^T W d): what a joint fit of several frames sums
        self._normal = lambda *a: normal(*a)[:2]

    def _free_fast(self, counts_c, w, budget):
        """Free lens, no telescope: the far-field series Taylor-expanded in the lens offset
        (:mod:`~nsmass.inference.expansion_free`), the lens held within
        :data:`LENS_TRUNC_SIGMAS` prior sd of the prior centre."""
        from .expansion import near_radius
        from .expansion_free import free_lens_bytes, free_lens_normal, free_lens_terms
        from .fit import DEFAULT_EPS, DEFAULT_ORDER

        spec = self.spec
        g, basis, prior = spec.grid, spec.basis, self.prior
        ps = g.pixscale
        self.delta_max = LENS_TRUNC_SIGMAS * spec.lens.sigma_pix * ps
        r = (near_radius(self.theta_max, basis.beta, basis.n_max, DEFAULT_EPS, pixscale=ps) + self.delta_max) / ps
        n_near = int(min(g.npix, np.pi * (r + 1) ** 2))
        require_memory(free_lens_bytes(g, basis, DEFAULT_ORDER, 4, n_near),
                       f"the collapsed model's free-lens series ({basis.size} shapelets, {n_near} near pixels)",
                       "lower n_max, narrow the lens prior or use --model full", budget)
        terms = free_lens_terms(counts_c, w, g.pix_to_arcsec(spec.lens.x, spec.lens.y), grid=g, basis=basis,
                                order=DEFAULT_ORDER, theta_max=self.theta_max, delta_max=self.delta_max)

        def normal(theta_e, zx, zy, sky):
            return free_lens_normal(terms, theta_e, zx, zy, sky, basis)

        def fn(theta_e, zx, zy, sky):
            A, P, dWd = normal(theta_e, zx, zy, sky)
            return solve_normal(A, P, dWd, prior)

        return fn, normal

    def _psf_fast(self, counts_c, w):
        """Fixed lens through the telescope: the convolved series of the counts and of a
        flat image (the sky enters linearly: ``P(sky) = P[counts] - sky P[1]``)."""
        from .expansion_psf import psf_expansion_marginal, psf_expansion_normal

        lk, spec = self._lk, self.spec
        tc, t1 = lk.terms_fn(counts_c, w), lk.terms_fn(jnp.ones_like(w), w)
        wsum, wn, wnn = jnp.sum(w), jnp.sum(w * counts_c), jnp.sum(w * counts_c * counts_c)
        basis, prior, light = spec.basis, self.prior, lk.lens_light

        def at_sky(sky):
            return tc._replace(P=tc.P - sky * t1.P, d_win=tc.d_win - sky, pWd=tc.pWd - sky * t1.pWd,
                               dWd=wnn - 2.0 * sky * wn + sky * sky * wsum)

        def fn(theta_e, zx, zy, sky):
            return psf_expansion_marginal(at_sky(sky), theta_e, lk.zx, lk.zy, basis=basis, prior_precision=prior,
                                          lens_light=light)

        def normal(theta_e, zx, zy, sky):
            T = at_sky(sky)
            return psf_expansion_normal(T, theta_e, lk.zx, lk.zy, basis=basis, lens_light=light) + (T.dWd,)

        return fn, normal

    def __call__(self, theta_e, zx, zy, sky):
        """:class:`~nsmass.inference.marginal.MarginalResult` (unnormalised).  A concrete
        ``theta_e`` beyond :attr:`theta_max` is refused; a traced one gives NaN there."""
        try:
            t = float(theta_e)
        except (TypeError, jax.errors.ConcretizationTypeError):
            t = None
        if t is not None and t > self.theta_max * (1 + 1e-9):
            raise InputError(f"theta_E = {t:g}\" is beyond the range this likelihood was built for "
                             f"(theta_max = {self.theta_max:g}\"): build it with a larger theta_max")
        return self._fn(theta_e, zx, zy, sky)

    def amplitude_draws(self, theta_e, zx, zy, sky, key):
        """Exact draws of the linear amplitudes (shapelet coefficients, then the lens's flux
        [photons] with lens light) from their Gaussian conditional posterior given each set of
        non-linear parameters (arrays of one length ``n``: theta_E [arcsec], lens position
        [arcsec], sky [counts/pixel]): with the draws of ``p(theta | data)`` these are draws of
        the joint posterior, as the full model's would be.  Returns ``(mean, draw)``, each
        ``(n, K)``.  Costs one likelihood evaluation per draw (no gradient)."""
        theta_e, zx, zy, sky = (jnp.atleast_1d(jnp.asarray(v, float)) for v in (theta_e, zx, zy, sky))
        keys = jax.random.split(key, theta_e.shape[0])
        prior = self.prior

        def one(a):
            t, x, y, s, k = a
            A, P = self._normal(t, x, y, s)
            return gaussian_amplitudes(A, P, prior, k)

        return jax.lax.map(jax.jit(one), (theta_e, zx, zy, sky, keys))

    def log_likelihood(self, theta_e, zx, zy, sky):
        """Normalised ``ln p(data | theta)``; ``-inf`` beyond the validated theta_E range.
        Differentiated by :func:`~nsmass.inference.marginal.marginal_neg2lnl`'s rule (one
        inverse for all tangents)."""
        A, P, dWd = self._normal3(theta_e, zx, zy, sky)
        neg2lnl, rcond = marginal_neg2lnl(A, P, dWd, self.prior)
        ll = -0.5 * (neg2lnl + self.constant)
        ok = (theta_e <= self.theta_max * (1 + 1e-9)) & jnp.isfinite(rcond) & jnp.isfinite(neg2lnl)
        return jnp.where(ok, ll, -jnp.inf)


def collapsed_lens_model(spec, likelihood):
    """NumPyro model over the non-linear sites only (``likelihood`` holds the data)."""
    theta_e, zx, zy, sky = sample_lens_parameters(spec)
    numpyro.factor("marginal_likelihood", likelihood.log_likelihood(theta_e, zx, zy, sky))
