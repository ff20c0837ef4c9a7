"""Point-mass lens equation: Einstein ring, image positions and magnification vs the
analytic Paczynski formula, flux conservation, behaviour at the singularity, gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from nsmass.model.core.lens import deflect, image_positions, magnification, point_source_magnification


def test_einstein_ring_maps_to_lens():
    te, zx, zy = 0.007, 0.01, -0.004
    ang = np.linspace(0, 2 * np.pi, 13)
    x, y = zx + te * np.cos(ang), zy + te * np.sin(ang)
    px, py, at = deflect(x, y, zx, zy, te**2)
    np.testing.assert_allclose(px, zx, atol=1e-15)
    np.testing.assert_allclose(py, zy, atol=1e-15)
    assert not np.any(at)


@pytest.mark.parametrize("u", [0.1, 0.5, 1.0, 3.0])
def test_point_source_magnification(u):
    te = 0.01
    rp, rm = (np.asarray(r) for r in image_positions(u))
    # both images map back to the source at (u te, 0)
    for r in (rp, rm):
        px, py, _ = deflect(r * te, 0.0, 0.0, 0.0, te**2)
        assert float(px) == pytest.approx(u * te, rel=1e-13)
    mu = abs(magnification(rp * te, 0.0, 0.0, 0.0, te**2)) + abs(magnification(rm * te, 0.0, 0.0, 0.0, te**2))
    # analytic: (u^2 + 2) / (u sqrt(u^2 + 4))
    assert float(mu) == pytest.approx((u * u + 2) / (u * np.sqrt(u * u + 4)), rel=1e-12)
    assert float(point_source_magnification(u)) == pytest.approx(float(mu), rel=1e-12)


def test_flux_conservation_small_source():
    """Surface brightness is conserved, so the lensed flux of a small source equals the
    point-source magnification times its unlensed flux (finite-source correction ~ rho^2)."""
    te, u, rho = 1.0, 0.6, 0.01
    n = 4001
    ax = np.linspace(-2.5, 2.5, n)
    h = ax[1] - ax[0]
    x, y = np.meshgrid(ax, ax)

    @jax.jit  # one fused program over the 16e6 samples, not one array per operation
    def lensed_flux(x, y):
        px, py, _ = deflect(x, y, 0.0, 0.0, te**2)
        return jnp.sum(jnp.exp(-((px - u) ** 2 + py**2) / (2 * rho**2)))

    flux = float(lensed_flux(jnp.asarray(x), jnp.asarray(y))) * h * h
    unlensed = 2 * np.pi * rho**2
    assert flux / unlensed == pytest.approx((u * u + 2) / (u * np.sqrt(u * u + 4)), rel=2e-3)


def test_lens_on_pixel_centre_is_finite():
    from nsmass.model.design import lensed_design
    from nsmass.model.shapelets import ShapeletBasis

    b = ShapeletBasis(0.03, 4)
    x = jnp.array([0.0, 0.004, -0.004])
    y = jnp.array([0.0, 0.0, 0.004])

    def total(zx, te):
        return jnp.sum(lensed_design(x, y, b, zx, 0.0, te))

    L = jax.jit(lambda te: lensed_design(x, y, b, 0.0, 0.0, te))(0.005)
    assert np.all(np.asarray(L[0]) == 0.0)  # defined: zero brightness on the lens
    assert np.all(np.isfinite(L))
    g = jax.jit(jax.grad(total, argnums=(0, 1)))(0.0, 0.005)
    assert all(np.isfinite(float(v)) for v in g)
    assert float(magnification(0.0, 0.0, 0.0, 0.0, 0.005**2)) == 0.0


def test_check_grads_lens_and_design():
    from nsmass.model.design import lensed_design
    from nsmass.model.shapelets import ShapeletBasis

    # jitted: check_grads then compiles one program per derivative instead of every
    # primitive one by one.  The derivatives nsmass takes: first order both ways, and the
    # second order forward-over-reverse (the curvature of -2 ln L, the MAP Hessian)
    defl = jax.jit(lambda zx, zy, s: deflect(jnp.array([0.013, -0.02]), jnp.array([0.004, 0.011]), zx, zy, s)[0])
    args = (0.001, -0.002, 2.5e-5)
    check_grads(defl, args, order=1, modes=["fwd", "rev"], eps=1e-6)
    check_grads(jax.jit(jax.jacrev(defl, argnums=(0, 1, 2))), args, order=1, modes=["fwd"], eps=1e-6)
    b = ShapeletBasis(0.03, 5)
    xs = jnp.linspace(-0.05, 0.05, 7)
    design = jax.jit(lambda te, zx: lensed_design(xs, 0.3 * xs + 0.001, b, zx, 0.002, te))
    check_grads(design, (0.005, 0.0101), order=1, modes=["fwd", "rev"], eps=1e-7)
    check_grads(jax.jit(jax.jacrev(design, argnums=(0, 1))), (0.005, 0.0101), order=1, modes=["fwd"], eps=1e-7)
