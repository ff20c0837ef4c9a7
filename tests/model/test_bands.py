"""The named 30-m PSFs (nsmass.model.bands) against the numbers they are quoted with."""

import numpy as np
import pytest

from nsmass.errors import InputError
from nsmass.model.bands import BANDS_UM, adaptive_optics, diffraction_limited, marechal
from nsmass.model.psf import ARCSEC_PER_RAD


def test_marechal_strehl_of_tmt_193nm():
    """193 nm RMS on axis: Strehl 0.39 / 0.58 / 0.74 in J / H / K (the figures TMT quotes)."""
    got = [marechal(BANDS_UM[b]) for b in "JHK"]
    assert got == pytest.approx([0.39, 0.58, 0.74], abs=0.006)


def test_ao_psf_holds_the_strehl_in_its_core():
    """The AO PSF's peak is the Strehl times the diffraction-limited (obscured) core's peak,
    plus the halo's small share there."""
    scale = 0.001
    ao = adaptive_optics("K", scale, half_arcsec=0.08)
    from nsmass.model.psf import PSF

    core = PSF.airy(30.0, BANDS_UM["K"], scale, obscuration=0.1, half=80).kernel
    halo = PSF.moffat(0.06, 2.5, scale, half=80).kernel
    s = marechal(BANDS_UM["K"])
    assert ao.kernel.max() == pytest.approx(s * core.max() + (1 - s) * halo.max(), rel=1e-9)
    assert ao.kernel.sum() == pytest.approx(1.0)


def test_diffraction_limited_first_dark_ring_at_1_22_lambda_over_d():
    scale = 0.0005
    psf = diffraction_limited("J", scale)
    k = psf.kernel
    c = psf.half
    row = k[c, c:]
    first_min = np.argmax(np.diff(row) > 0) * scale  # where the profile first turns up again
    assert first_min == pytest.approx(1.22 * 1.25e-6 / 30.0 * ARCSEC_PER_RAD, abs=1.5 * scale)
    with pytest.raises(InputError, match="unknown band"):
        diffraction_limited("Z", scale)
