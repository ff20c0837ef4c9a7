"""Likelihood builds side by side on a CPU.

One build of a dense design through the telescope keeps about one core busy (its FFTs run
largely on one thread): on this project's 2-core machine six builds of 496 shapelets on a
71 x 71 image through the 30-m H PSF took 3.8 s one after another and 2.7 s dispatched from
two threads, the same numbers bit for bit.  So where a fit needs several builds that do not
depend on each other -- a scan's grid, the best fit's own grid -- they go :data:`MAX_WORKERS`
at a time, the first alone (see :func:`map_builds`); searches that do not depend on each
other -- the best fit's two error crossings, the evidence's two rungs in doubt, a parabolic
search's first points -- run side by side (:func:`side_by_side`).  Only on a CPU backend (a GPU runs one
program at a time anyway), and only where that many builds fit the memory budget together
(the caller's check).  (A build split into two halves of its columns from two threads was
measured and not kept: 0.53 -> 0.43 s a build alone, but slower in a whole default scan, 41 x 41
47 / 40 -> 48 / 51 s, with more system time for the halves' copies.)
"""

import os
from concurrent.futures import ThreadPoolExecutor

import jax

__all__ = ["MAX_WORKERS", "build_workers", "map_builds", "side_by_side"]

MAX_WORKERS = 2  # measured on 2 cores; more threads would multiply the builds' temporaries


def build_workers(need=0, budget=None):
    """How many builds may run at once: ``MAX_WORKERS`` (at most the CPU count) on a CPU
    backend, 1 on an accelerator or where ``need`` bytes a build would not fit ``budget``
    (bytes; None: no check) that many times."""
    if jax.default_backend() != "cpu":
        return 1
    w = max(1, min(MAX_WORKERS, os.cpu_count() or 1))
    while w > 1 and budget is not None and w * need > budget:
        w -= 1
    return w


def map_builds(fn, xs, workers=1):
    """``[fn(x) for x in xs]``, up to ``workers`` at once (threads; the order kept; an
    exception in one is raised here).  The first runs alone: a program's first call compiles
    it, and two first calls at once would compile it twice."""
    xs = list(xs)
    if workers <= 1 or len(xs) < 3:
        return [fn(x) for x in xs]
    first = fn(xs[0])
    with ThreadPoolExecutor(min(workers, len(xs) - 1)) as ex:
        return [first] + list(ex.map(fn, xs[1:]))


def side_by_side(calls, workers=1):
    """``[c() for c in calls]``, up to ``workers`` at once (threads; the order kept; an
    exception in one is raised here).  Unlike :func:`map_builds` none runs alone first: for
    calls of programs already compiled (the best fit's two error crossings, a search's first
    points)."""
    calls = list(calls)
    if workers <= 1 or len(calls) < 2:
        return [c() for c in calls]
    with ThreadPoolExecutor(min(workers, len(calls))) as ex:
        return [f.result() for f in [ex.submit(c) for c in calls]]
