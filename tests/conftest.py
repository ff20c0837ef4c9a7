import os
import tempfile
from pathlib import Path

import jax
import numpy as np
import pytest

import nsmass

jax.config.update("jax_enable_x64", True)
# one persistent compilation cache for this test session, shared with the notebook kernels
# and CLI calls it starts (they inherit the variable): identical programs compile once.
# Fresh per session, so no run depends on what an earlier one left behind.
os.environ[nsmass.CACHE_ENV] = tempfile.mkdtemp(prefix="nsmass-jax-cache-")
nsmass.enable_compilation_cache()

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def tol(dtype=np.float64, scale=1.0):
    """dtype-aware tolerance: ~1e3 ulp of the dtype, times ``scale``."""
    return float(np.finfo(dtype).eps) * 1e3 * scale


@pytest.fixture(scope="session")
def shared_dir():
    if not SHARED.exists():
        pytest.skip(f"../shared is absent ({SHARED}): the paper/data it holds are needed for this test")
    return SHARED
