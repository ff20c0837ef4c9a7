"""Timing helper shared by the benchmarks (not a benchmark itself)."""

import time

import jax
import numpy as np


def median_time(fn, repeat=7, warm=1):
    """Median wall time [s] of ``fn()`` (its result blocked on) over ``repeat`` calls, after
    ``warm`` untimed ones (compilation, first-touch)."""
    for _ in range(warm):
        jax.block_until_ready(fn())
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))
