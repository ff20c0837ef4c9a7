"""Point-mass lens: ray shooting, magnification, safe at the singularity.

All angles in arcsec.  ``theta_e2`` is the Einstein radius squared (the quantity lensing
is linear in); helpers taking ``theta_e`` square it.

At the lens position itself (``theta == z``) the deflection diverges and the image
point maps to infinity in the source plane.  Every smooth, decaying source (shapelets,
Sersic with a core) tends to zero there, so the *lensed surface brightness* at the lens is
defined as 0.  :func:`deflect` therefore returns a ``far`` flag and a finite source
position; brightness functions multiply by ``~at_lens``.  The double-``where`` keeps the
gradient finite too (no NaN leaks through ``0 * inf``).
"""

import jax.numpy as jnp

__all__ = ["deflect", "magnification", "point_source_magnification", "image_positions"]

# |theta - z|^2 below this (arcsec^2) counts as "on the lens": 1e-24 arcsec^2 is a
# separation of 1 picoarcsec, far below any pixel or Einstein radius in this package.
_R2_TINY = 1e-24


def deflect(x, y, zx, zy, theta_e2):
    """Source-plane position of image-plane points.

    phi = theta - theta_E^2 (theta - z) / |theta - z|^2

    Returns ``(phix, phiy, at_lens)``.  Where ``at_lens`` is True the returned position
    is the image point itself (finite placeholder); callers must zero the brightness.
    """
    dx = x - zx
    dy = y - zy
    r2 = dx * dx + dy * dy
    at_lens = r2 < _R2_TINY
    safe_r2 = jnp.where(at_lens, 1.0, r2)
    f = jnp.where(at_lens, 0.0, theta_e2 / safe_r2)
    return x - f * dx, y - f * dy, at_lens


def magnification(x, y, zx, zy, theta_e2):
    """Signed magnification ``1 / det A`` at image-plane points: ``1/(1 - theta_E^4/r^4)``.

    Zero at the lens itself (the limit r -> 0), infinite on the Einstein ring.
    """
    dx = x - zx
    dy = y - zy
    r2 = dx * dx + dy * dy
    at_lens = r2 < _R2_TINY
    safe_r2 = jnp.where(at_lens, 1.0, r2)
    det = 1.0 - theta_e2 * theta_e2 / (safe_r2 * safe_r2)
    return jnp.where(at_lens, 0.0, 1.0 / det)


def image_positions(u):
    """Radii (in units of theta_E, signed along the source direction) of the two images
    of a point source at impact parameter ``u`` (in theta_E): ``(u +- sqrt(u^2+4))/2``."""
    s = jnp.sqrt(u * u + 4.0)
    return 0.5 * (u + s), 0.5 * (u - s)


def point_source_magnification(u):
    """Total magnification of a point source at impact parameter u (units of theta_E):
    ``(u^2 + 2) / (u sqrt(u^2 + 4))`` (Paczynski 1986)."""
    return (u * u + 2.0) / (u * jnp.sqrt(u * u + 4.0))
