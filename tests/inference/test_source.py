"""The source model chosen by the evidence, and the misfit tests, on images rendered by
lenstronomy (:mod:`nsmass.studies.render`), not by nsmass's simulator.

Independent references: lenstronomy's own shapelet source and ray tracing (a source in
the basis is recovered exactly), a direct maximum-likelihood fit of the prior's law to the
true coefficients (what the evidence must find at high S/N), and the chi^2 distribution
(a correct fit does not warn; a basis too small or a prior too tight does)."""

import numpy as np
import pytest
from scipy.optimize import minimize

from nsmass.observation.exposure import ImageData
from nsmass.errors import InputError
from nsmass.inference.fit import LensLikelihood, chi2_sigma
from nsmass.inference.source import choose_source
from nsmass.model.psf import PSF
from nsmass.model.shapelets import ShapeletBasis
from nsmass.model.source_prior import OrderPrior
from nsmass.studies.render import render_lensed, shapelet_source

PIX, THETA, LENS_PIX = 0.004, 0.010, (2.5, -2.5)
LENS_XY = (LENS_PIX[0] * PIX, LENS_PIX[1] * PIX)
BETA, NMAX = 0.02, 6


def _coefficients(nmax, prior, seed):
    return np.random.default_rng(seed).normal(0.0, prior.sigma(ShapeletBasis(BETA, nmax, "triangular")))


def test_chi2_sigma_is_the_gaussian_z_of_the_chi2_tail():
    """The z of scipy's exact chi^2 tail at 1, 3, 5 and 8 sigma (dof 50-5000); where that
    tail underflows float64, Wilson-Hilferty against mpmath's 50-digit tail: chi^2 = 10^4
    at 5000 dof has p = 5.5e-336, z = 39.25 (the transform gives 38.99)."""
    from scipy.stats import chi2, norm

    for dof in (50, 500, 5000):
        for z in (1.0, 3.0, 5.0, 8.0):
            assert chi2_sigma(chi2.isf(norm.sf(z), dof), dof) == pytest.approx(z, abs=1e-6)
    assert chi2_sigma(10000.0, 5000) == pytest.approx(39.25, rel=0.01)
    assert chi2_sigma(4500.0, 5000) < -5


def test_lenstronomy_source_in_the_basis_gives_theta_e_exactly():
    """A shapelet source rendered by lenstronomy (its SHAPELETS profile and POINT_MASS ray
    tracing, 5x5 sub-pixels, the whole 0.8-mas J Airy kernel at the sub-pixel scale, the
    field padded), noise-free: the flat-prior fit in the same basis finds theta_E to 1e-5
    relative (measured 1.0e-6)."""
    psf = PSF.airy(30.0, 1.25, PIX / 5, obscuration=0.3, half=37)
    a = _coefficients(NMAX, OrderPrior(1.0, 1.0), 3)
    img = render_lensed(shapelet_source(a, NMAX, BETA), THETA, LENS_XY, npix=21, pixscale=PIX, kernel=psf.kernel,
                        supersample=5, pad_arcsec=0.05)
    data = ImageData(img, np.full(img.shape, (1e-3 * img.max()) ** 2), PIX, psf=psf)
    fit = LensLikelihood(data, ShapeletBasis(BETA, NMAX, "triangular"), LENS_PIX, method="direct",
                         theta_e_max=0.014).best_fit(0.006, 0.014, n_grid=9)
    assert fit.theta_e == pytest.approx(THETA, rel=1e-5)


@pytest.fixture(scope="module")
def in_basis():
    """A lenstronomy-rendered source in the n_max = 10 basis, its coefficients drawn from
    an order-law prior, no PSF, Gaussian noise of 0.1 % of the peak."""
    nmax, prior = 10, OrderPrior(300.0, 1.0)
    a = _coefficients(nmax, prior, 1)
    img = render_lensed(shapelet_source(a, nmax, BETA), 0.006, LENS_XY, npix=31, pixscale=PIX, supersample=1,
                        pad_arcsec=0.0)
    rng = np.random.default_rng(11)
    sig = 1e-3 * img.max()
    var = np.full(img.shape, sig**2)
    # the coefficients in nsmass's units (lenstronomy normalises its shapelets otherwise):
    # the exact least-squares amplitudes of the noise-free image, which lies in the basis
    exact = LensLikelihood(ImageData(img, var, PIX), ShapeletBasis(BETA, nmax, "triangular"), LENS_PIX,
                           method="direct").amplitudes(0.006)[0]
    return ImageData(img + rng.normal(0.0, sig, img.shape), var, PIX), exact, nmax


def test_evidence_recovers_n_max_beta_and_the_prior_law(in_basis):
    """The evidence at the true theta_E picks the true n_max among 6..14, beta within 2 %,
    and the law's (amplitude, decay) of a direct maximum-likelihood fit of
    ``N(0, sigma_n^2)`` to the true coefficients (the evidence's limit at high S/N):
    amplitude to 2 %, decay to 0.01."""
    data, a, nmax = in_basis
    per_n = {n: choose_source(data, LENS_PIX, 0.006, n_max=n, beta=BETA) for n in (6, 8, 10, 12, 14)}
    assert min(per_n, key=lambda n: per_n[n].neg2lnz) == nmax
    ch = choose_source(data, LENS_PIX, 0.006, n_max=nmax, beta_bounds=(0.01, 0.04))
    assert ch.basis.beta == pytest.approx(BETA, rel=0.02)
    assert not ch.warnings
    log1n = np.log1p(np.add(*ShapeletBasis(BETA, nmax, "triangular").indices))

    def nll(p):
        s2 = np.exp(2 * (p[0] - p[1] * log1n))
        return np.sum(np.log(s2) + a**2 / s2)

    u, decay = minimize(nll, [5.0, 1.0]).x
    ref = choose_source(data, LENS_PIX, 0.006, n_max=nmax, beta=BETA)
    assert ref.prior.amplitude == pytest.approx(np.exp(u), rel=0.02)
    assert ref.prior.decay == pytest.approx(decay, abs=0.01)


def test_the_fit_after_the_evidence_search_runs_the_searchs_program(in_basis, compile_events):
    """The dense fit of the chosen basis builds its normal equations with the evidence
    search's compiled program (beta traced): no normal-equation program of its own, and the
    same numbers as a design matrix built apart (numpy products) to 1e-10."""
    data, _, nmax = in_basis
    ch = choose_source(data, LENS_PIX, 0.006, n_max=nmax, beta=1.1 * BETA)  # (a basis no fit has used)
    seen = len(compile_events)
    lk = LensLikelihood(data, ch.basis, LENS_PIX, prior_sigma=ch.prior_sigma, method="direct")
    A, P, dWd = lk.normal_at(0.0061)
    lk.evaluate(0.0061)
    assert not [n for n in compile_events[seen:] if "normal" in n and "solve_normal" not in n]
    L = lk._dense_design(0.0061)
    w, d = data.weights.ravel(), data.clean_image.ravel()
    np.testing.assert_allclose(A, L.T @ (L * w[:, None]), rtol=0, atol=1e-10 * np.abs(A).max())
    np.testing.assert_allclose(P, L.T @ (w * d), rtol=0, atol=1e-10 * np.abs(P).max())
    assert dWd == pytest.approx(np.sum(w * d * d), rel=1e-12)


def _fit(data, basis, prior_sigma=None):
    lk = LensLikelihood(data, basis, LENS_PIX, theta_e_max=0.012, prior_sigma=prior_sigma, method="direct")
    f = lk.best_fit(0.002, 0.012, n_grid=9)
    return f, lk.misfit(f), f.problems() + lk.misfit_problems(lk.misfit(f))


def test_misfit_is_silent_on_a_correct_fit_and_warns_on_a_small_basis_or_tight_prior(in_basis):
    data, a, nmax = in_basis
    good, m_good, p_good = _fit(data, ShapeletBasis(BETA, nmax, "triangular"))
    assert good.theta_e == pytest.approx(0.006, rel=0.01)
    assert abs(good.chi2_sigma) < 3 and abs(m_good["sigma"]) < 3 and not p_good
    small, m_small, p_small = _fit(data, ShapeletBasis(BETA, 4, "triangular"))
    assert small.chi2_sigma > 3 and m_small["significant"]
    assert any("does not hold the data" in p for p in p_small) and any("near the lens" in p for p in p_small)
    tight, _, p_tight = _fit(data, ShapeletBasis(BETA, nmax, "triangular"), prior_sigma=0.01 * np.abs(a).max())
    assert tight.chi2_sigma > 3 and any("does not hold the data" in p for p in p_tight)
    # the effective dof of a prior fit: fewer determined amplitudes than coefficients
    assert tight.dof > good.dof


def test_bad_ranges_are_refused(in_basis):
    data, _, _ = in_basis
    with pytest.raises(InputError, match="decay range"):
        choose_source(data, LENS_PIX, 0.006, n_max=6, decay_bounds=(2.0, 1.0))
    with pytest.raises(InputError, match="beta range"):
        choose_source(data, LENS_PIX, 0.006, n_max=6, beta_bounds=(0.03, 0.01))
    with pytest.raises(InputError, match="theta_E"):
        choose_source(data, LENS_PIX, -1.0)


@pytest.fixture(scope="module")
def in_basis_14():
    """A lenstronomy-rendered source in the n_max = 14 basis (order-law coefficients), no
    PSF, Gaussian noise of 1 % of the peak: the ladder climbs past it on rungs built once."""
    nmax = 14
    a = _coefficients(nmax, OrderPrior(300.0, 1.0), 1)
    img = render_lensed(shapelet_source(a, nmax, BETA), 0.006, LENS_XY, npix=31, pixscale=PIX, supersample=1,
                        pad_arcsec=0.0)
    sig = 1e-2 * img.max()
    noisy = img + np.random.default_rng(11).normal(0.0, sig, img.shape)
    return ImageData(noisy, np.full(img.shape, sig**2), PIX), None, nmax


@pytest.mark.parametrize("case", ["in_basis", "in_basis_14"])
def test_the_ladder_builds_rungs_once_and_chooses_what_searching_every_rung_chooses(case, request):
    """The ladder builds a rung once at its neighbour's beta and searches beta where the gain
    rule is in doubt, for the rung chosen and below it while that is built once.  Reference:
    every rung's beta searched by Brent on the whole range at the same theta_E (``n_max``
    given) and the stop rule applied to those: the same n_max (the true one), its beta within
    2 BETA_XATOL in ln beta and -2 ln Z within 0.5 (BETA_FTOL); the ladder climbs at least as
    far; a rung built once lies above its searched value (an upper bound, as the rule
    assumes).  The n_max 10 source at 0.1 % noise has an evidence so sharp in beta that its
    rung 10, built at the pilot's beta, looked 570 worse than its optimum 0.006 away."""
    from nsmass.inference.source import BETA_FTOL, BETA_XATOL, STOP_GAIN

    data, _, nmax = request.getfixturevalue(case)
    ch = choose_source(data, LENS_PIX, 0.006, theta_range=(0.003, 0.012))
    ref = {c["nmax"]: choose_source(data, LENS_PIX, ch.theta_pilot, n_max=c["nmax"]) for c in ch.candidates}
    stop = next(n for n in sorted(ref)[1:] if ref[n - 4].neg2lnz - ref[n].neg2lnz < STOP_GAIN)
    want = min((n for n in ref if n <= stop), key=lambda n: ref[n].neg2lnz)
    assert want == nmax and ch.basis.n_max == nmax and ch.candidates[-1]["nmax"] >= stop
    assert abs(np.log(ch.basis.beta / ref[nmax].basis.beta)) < 2 * BETA_XATOL
    assert ch.neg2lnz == pytest.approx(ref[nmax].neg2lnz, abs=BETA_FTOL)
    rows = {c["nmax"]: c for c in ch.candidates}
    assert rows[nmax]["searched"] and rows[stop]["searched"]
    once = [n for n in rows if not rows[n]["searched"]]
    assert all(rows[n]["neg2lnz"] >= ref[n].neg2lnz - 1e-6 for n in once)
    if case == "in_basis_14":
        assert once == [6]


def test_rungs_built_once_at_one_beta_share_one_build_of_the_highest(in_basis_14, monkeypatch):
    """Rungs the ladder builds once at one beta take their normal equations from one build of
    the highest admissible rung there (the triangular basis is nested, the lens's light the
    last column): every rung evaluated that way has the (A, P, d'Wd) of its own build to 1e-12
    (relative to A's largest entry), and that (beta, theta_E) is built once above its size.  The
    square set is not nested: there every evaluation has its own build's normal equations."""
    import nsmass.inference.source as S

    data, _, _ = in_basis_14
    builds, evals = [], []
    build, prior = S.normal_at_beta, S.optimise_order_prior

    def spy_build(beta, *a, **k):
        builds.append((len(k["n1"]), float(beta), float(a[6])))
        return build(beta, *a, **k)

    def spy_prior(A, P, dWd, basis, **k):
        evals.append((np.array(A), np.array(P), float(dWd), basis, builds[-1][2]))  # (the theta_E last built)
        return prior(A, P, dWd, basis, **k)

    monkeypatch.setattr(S, "normal_at_beta", spy_build)
    monkeypatch.setattr(S, "optimise_order_prior", spy_prior)
    ch = choose_source(data, LENS_PIX, 0.006, theta_range=(0.003, 0.012), lens_light="point")
    monkeypatch.undo()
    inst, args, point = S._source_setup(data, LENS_PIX, None, "point")
    shared = [e for e in evals if (e[3].size, e[3].beta, e[4]) not in builds]
    assert len({e[3].n_max for e in shared}) >= 2 and {e[4] for e in shared} == {ch.theta_pilot}, shared
    for A, P, dWd, basis, theta in shared:
        above = [b for b in builds if b[1:] == (basis.beta, theta) and b[0] > basis.size]
        assert len(above) == 1, builds
        own = [np.asarray(v) for v in build(basis.beta, *args, theta, point, **S.normal_static(basis, inst))]
        assert A.shape == (basis.size + 1,) * 2
        np.testing.assert_allclose(A, own[0], rtol=0, atol=1e-12 * np.abs(own[0]).max())
        np.testing.assert_allclose(P, own[1], rtol=0, atol=1e-12 * np.abs(own[1]).max())
        assert dWd == pytest.approx(float(own[2]), rel=1e-14)
    # the square set is not nested: every rung's normal equations are its own
    builds.clear(), evals.clear()
    monkeypatch.setattr(S, "normal_at_beta", spy_build)
    monkeypatch.setattr(S, "optimise_order_prior", spy_prior)
    choose_source(data, LENS_PIX, 0.006, theta_range=(0.003, 0.012), kind="square", lens_light="point")
    monkeypatch.undo()
    assert len({e[3].n_max for e in evals}) >= 3
    for A, P, dWd, basis, theta in evals:
        own = np.asarray(build(basis.beta, *args, theta, point, **S.normal_static(basis, inst))[0])
        np.testing.assert_allclose(A, own, rtol=0, atol=1e-12 * np.abs(own).max())


def test_normal_equations_through_a_telescope_share_their_programs_across_n_max(compile_events):
    """Through an instrument, the normal equations of every n_max run the same lensed-factor
    and column-block programs (only the K-sized products compile per rung), and equal numpy
    products of the dense design (model.design.telescope_design) to 1e-10, with the lens's
    light."""
    import jax.numpy as jnp

    from nsmass.inference.source import _source_setup, normal_at_beta, normal_static
    from nsmass.model.design import telescope_design
    from nsmass.model.instrument import Instrument

    psf = PSF.airy(30.0, 1.25, PIX / 2, obscuration=0.3, half=15)
    rng = np.random.default_rng(5)
    img = rng.normal(1.0, 0.1, (15, 15))
    data = ImageData(img, np.full(img.shape, 0.01), PIX, psf=psf)
    inst, args, point = _source_setup(data, LENS_PIX, None, "point")
    got = {}
    for n in (6, 10):
        seen = len(compile_events)
        basis = ShapeletBasis(0.015, n, "triangular")
        got[n] = [np.asarray(v) for v in normal_at_beta(0.015, *args, 0.008, point, **normal_static(basis, inst))]
        new = compile_events[seen:]
        if n == 10:
            assert new and all("_products" in c for c in new), new
        L = np.asarray(telescope_design(data.grid, basis, *LENS_XY, jnp.asarray(0.008), Instrument(data.grid, psf),
                                        "point"))
        w, d = data.weights.ravel(), data.clean_image.ravel()
        A, P, dWd = got[n]
        np.testing.assert_allclose(A, L.T @ (L * w[:, None]), rtol=0, atol=1e-10 * np.abs(A).max())
        np.testing.assert_allclose(P, L.T @ (w * d), rtol=0, atol=1e-10 * np.abs(P).max())
        assert dWd == pytest.approx(np.sum(w * d * d), rel=1e-12)


def test_parabolic_search_finds_minima_to_its_tolerance_in_few_evaluations():
    """Against the analytic minima: a quadratic (found at its first vertex), a skewed smooth
    curve (exp(x) - 2x, minimum at ln 2) started 0.09 and 0.3 away, a minimum beyond the
    bound (the bound returned), and a cubic from a grid point with a far neighbour (to xatol in
    8 evaluations); the known start value costs no evaluation."""
    from nsmass.inference.optimize import parabolic_search
    from nsmass.inference.source import BETA_FTOL, BETA_STEP, BETA_XATOL

    tol = dict(step=BETA_STEP, xatol=BETA_XATOL, ftol=BETA_FTOL)

    def counted(fn):
        calls = []

        def f(x):
            calls.append(x)
            return fn(x)

        return f, calls

    f, calls = counted(lambda x: 16.0 * (x - 0.03) ** 2)
    pts = parabolic_search(f, 0.0, -0.5, 0.5, known={0.0: 16.0 * 0.03**2}, **tol)
    assert min(pts, key=pts.get) == pytest.approx(0.03, abs=1e-12) and len(calls) == 3 and 0.0 not in calls
    for start in (np.log(2) + 0.09, np.log(2) - 0.3):
        f, calls = counted(lambda x: 1e3 * (np.exp(x) - 2 * x))
        pts = parabolic_search(f, start, start - 0.5, start + 0.5, **tol)
        assert abs(min(pts, key=pts.get) - np.log(2)) < BETA_XATOL and len(calls) <= 8
    f, calls = counted(lambda x: (x - 1.0) ** 2)
    pts = parabolic_search(f, 0.0, -0.5, 0.2, **tol)
    assert max(pts) == 0.2 and min(pts, key=pts.get) == 0.2
    # a best fit's start: the lowest of a coarse grid's points, its far neighbour known (the
    # parabolas through the neighbours crept in from the near side: 19 evaluations, short of xatol)
    cubic = lambda x: (x - 0.7) ** 2 + 0.2 * (x - 0.7) ** 3  # noqa: E731
    f, calls = counted(cubic)
    pts = parabolic_search(f, 0.3, -1.0, 3.0, step=0.05, xatol=1e-6, ftol=1e-9,
                           known={x: cubic(x) for x in (-1.0, 0.3, 3.0)}, max_evals=40)
    assert abs(min(pts, key=pts.get) - 0.7) < 1e-6 and len(calls) <= 8


def test_a_beta_search_that_ends_on_its_bound_warns(in_basis):
    """beta_bounds that exclude the source's true beta (0.02"): the first rung's Brent, the
    ladder's parabolic searches and the chosen rung all end on the range's lower bound, and
    the choice says so for the rung chosen (and the rung is not silently kept inside)."""
    data, _, _ = in_basis
    ch = choose_source(data, LENS_PIX, 0.006, theta_range=(0.003, 0.012), beta_bounds=(0.03, 0.06))
    assert ch.basis.beta == pytest.approx(0.03, rel=0.03)
    assert any(f"n_max {ch.basis.n_max}: beta stopped at the bound" in w for w in ch.warnings), ch.warnings
    one = choose_source(data, LENS_PIX, 0.006, n_max=10, beta_bounds=(0.03, 0.06))
    assert any("beta stopped at the bound" in w for w in one.warnings)
