import os
from pathlib import Path

# The suite compiles ~2000 XLA programs and runs most of them for milliseconds: LLVM at -O0
# compiles them ~35 % faster, and JAX's jax_disable_most_optimizations (-O0 plus no
# expensive LLVM passes) takes another 15-25 % of the suite's CPU off (IEEE arithmetic
# either way -- XLA:CPU never enables fast-math unless asked -- so the numbers are the same).
# Not used: XLA:CPU's classic emitters (--xla_cpu_use_fusion_emitters=false) would take the
# suite from ~19 to ~13 min of CPU, but together with -O0 they miscompile the campaign batch
# of tests/test_cli_psf.py::test_mc_with_lens_light (a zero-count pixel drawn at 85,000 sky
# counts per pixel; either flag alone is correct), and with -O1 they save only ~13 %.
# Set before JAX is imported and creates its CPU client; inherited by the notebook kernels.
# A user's own XLA_FLAGS level or JAX_DISABLE_MOST_OPTIMIZATIONS wins.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import nsmass  # noqa: E402

jax.config.update("jax_enable_x64", True)
# No persistent compilation cache in the suite (the notebook kernels, the CLI calls and the
# Dask workers inherit the setting).  Three fresh-clone runs died of a segmentation fault in
# XLA's executable serialisation for the cache (tests/test_cli_psf.py, ~13 minutes in); a
# fourth, without the cache, died in XLA's compiler at the same test, so the cache was not
# the cause: the runs passed once test_scan_fits_the_registration_offsets ran its scans in
# child processes.  The cache has stayed off since (it saved ~15 s); the CLI keeps its cache.
os.environ[nsmass.CACHE_ENV] = "off"

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def tol(dtype=np.float64, scale=1.0):
    """dtype-aware tolerance: ~1e3 ulp of the dtype, times ``scale``."""
    return float(np.finfo(dtype).eps) * 1e3 * scale


@pytest.fixture(scope="session")
def shared_dir():
    if not SHARED.exists():
        pytest.skip(f"../shared is absent ({SHARED}): the paper/data it holds are needed for this test")
    return SHARED
