import os
from pathlib import Path

# The suite compiles ~2000 XLA programs and runs most of them for milliseconds, so it
# compiles with cheaper settings than users get: JAX's jax_disable_most_optimizations (LLVM
# at -O0, no expensive LLVM passes; ~45 % off the suite's CPU when it was introduced),
# XLA:CPU's classic emitters instead of its newer MLIR-based fusion emitters (slower to set up
# per program) and one codegen split per program.  The last two, measured on the whole suite on
# 2026-12-18 between 18:43 and 19:20: 641 and 632 s of CPU without them, 491 s with the
# classic emitters alone, 392 s with both.
# IEEE arithmetic either way (XLA:CPU never enables fast-math unless asked), and
# tests/test_compiler_settings.py checks on every run that these settings reproduce the
# numbers of XLA's defaults (fits, -2 ln L, a log density and its gradient).  (On 2026-12-17
# the classic emitters were suspected of one bad Poisson draw, in the runs that also died of
# segfaults traced to another test's in-process programs; neither recurred since.)
# Set before JAX is imported and creates its CPU client; inherited by the notebook kernels,
# the CLI children and the Dask workers.  A user's own XLA_FLAGS choices win.
# XLA's Eigen thread pool is off as well: the suite's programs are too small to gain from two
# threads, which cost CPU in hand-offs (measured on tests/inference/test_nuts.py and test_paths.py:
# 123.6 -> 117.1 s of CPU, wall 131 -> 119 s; on the PSF-heavy test_cli_source, test_psf_fit and
# studies/: 93.3 -> 91.4 s of CPU, wall 74 -> 80 s -- the suite's measure is CPU).
_FLAGS = {"xla_backend_optimization_level": "0", "xla_cpu_use_fusion_emitters": "false",
          "xla_cpu_parallel_codegen_split_count": "1", "xla_cpu_multi_thread_eigen": "false"}
_given = os.environ.get("XLA_FLAGS", "")
os.environ["XLA_FLAGS"] = " ".join([_given] + [f"--{k}={v}" for k, v in _FLAGS.items() if k not in _given]).strip()
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
# (numpy/scipy: OpenBLAS single-threaded likewise, for the same reason)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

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


PSRCAT_SUBSET = Path(__file__).resolve().parent / "data" / "psrcat" / "psrcat-1.59-subset.db"


@pytest.fixture(scope="session")
def psrcat_subset():
    """Seven pulsars' entries of psrcat 1.59, verbatim (tests/data/psrcat/README.md)."""
    return PSRCAT_SUBSET


@pytest.fixture
def compile_events():
    """The names of the XLA programs compiled while the test runs (jax.monitoring's backend
    compile event, any thread)."""
    seen = []

    def listen(event, duration, fun_name=None, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            seen.append(fun_name)

    jax.monitoring.register_event_duration_secs_listener(listen)
    yield seen
    jax.monitoring.unregister_event_duration_listener(listen)


def simulated_image(path, seed, theta_e=0.006, npix=21, photons=2e6):
    """``nsmass simulate`` of the paper's galaxy (lens at (2.5, -2.5) pixels) to ``path``."""
    from nsmass.cli import main

    assert main(["simulate", "--theta-e", str(theta_e), "--seed", str(seed), "--npix", str(npix), "--photons",
                 str(photons), "--out", str(path)]) == 0
    return path
