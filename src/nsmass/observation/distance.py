"""A pulsar's distance from its dispersion measure, through a Galactic electron-density model.

:func:`ne2025_distance_pc` integrates NE2025 (Ocker & Cordes 2026; the maintained successor
of NE2001, Cordes & Lazio 2002) along the sightline with ``mwprop``, the authors' Python
implementation (optional: ``pip install mwprop``, or the ``dm`` extra; GPL-3.0, imported
only when a DM distance is asked for).  The ATNF catalogue's own ``DIST_DM`` is YMW16
(Yao, Manchester & Wang 2017), read by :mod:`nsmass.observation.ephemeris`.

Neither model states a per-sightline uncertainty, so the width of the log-normal distance
prior is measured (``benchmarks/studies/dm_distances.py``, ``benchmarks/results/
dm_distances.json``): over the 48 pulsars of psrcat 1.59 with a parallax of >= 5 sigma
and a DM, the rms of ``ln(D_model / (1/PX))`` is 0.31 for NE2025 and 0.45 for psrcat's
YMW16 ``DIST_DM`` (median offsets +0.05 and -0.01; 95 % within a factor 2.0 and 2.5).
The parallax errors themselves contribute < 0.1 of it (0.29 and 0.43 without them), so
the rms is used as it is.  NE2025 was fitted to most of these parallaxes, so its 0.31 is
an in-sample number: for a pulsar far from any calibrator it is, if anything, optimistic.
YMW16's own statement (95 % of distances with a relative error below 0.9) would give
~0.32; the measured 0.45 is used.
"""

import contextlib
import io
import math
import warnings
from functools import lru_cache

from ..errors import InputError

__all__ = ["NE2025_SIGMA_LN", "YMW16_SIGMA_LN", "ne2025_available", "ne2025_distance_pc"]

NE2025_SIGMA_LN = 0.31
YMW16_SIGMA_LN = 0.45


def ne2025_available():
    """Whether mwprop (NE2025) can be imported here."""
    import importlib.util

    return importlib.util.find_spec("mwprop") is not None


@lru_cache(maxsize=256)
def _ne2025(l_deg, b_deg, dm):
    try:
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from mwprop.nemod.NE2025 import ne2025

            _, values, _, _ = ne2025(l_deg, b_deg, dm, 1, classic=False)
    except ImportError as e:
        raise InputError("a DM distance through NE2025 needs mwprop (pip install mwprop, or nsmass[dm]); "
                         f"it could not be imported ({e}). Give --distance-pc or a parallax instead") from None
    return float(values["DIST"]), str(values["limdist"]).strip()


def ne2025_distance_pc(ra_deg, dec_deg, dm):
    """NE2025's distance [pc] of a source at ICRS ``(ra_deg, dec_deg)`` with dispersion
    measure ``dm`` [pc cm^-3].  Raises :class:`InputError` for a DM that is not a positive
    finite number and where the sightline's whole model column is smaller than ``dm``
    (NE2025 then gives only a lower limit, which is no distance prior)."""
    from astropy.coordinates import SkyCoord

    if not (isinstance(dm, (int, float)) and math.isfinite(dm) and dm > 0):
        raise InputError(f"a DM distance needs a positive, finite DM [pc cm^-3], got {dm!r}")
    g = SkyCoord(ra_deg, dec_deg, unit="deg", frame="icrs").galactic
    d_kpc, limit = _ne2025(round(float(g.l.deg), 6), round(float(g.b.deg), 6), float(dm))
    if limit:
        raise InputError(f"DM = {dm:g} pc cm^-3 exceeds NE2025's whole column towards (l, b) = "
                         f"({g.l.deg:.2f}, {g.b.deg:.2f}) deg: the model gives only a lower limit "
                         f"(> {1000 * d_kpc:.0f} pc), not a distance. Give --distance-pc")
    if not (math.isfinite(d_kpc) and d_kpc > 0):
        raise InputError(f"NE2025 returned no distance for DM = {dm:g} towards ({g.l.deg:.2f}, {g.b.deg:.2f}) deg")
    return 1000.0 * d_kpc
