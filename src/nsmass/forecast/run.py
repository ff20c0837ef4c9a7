"""Run a forecast grid on Dask: every chunk of realisations of every configuration is one
task; results stream back to the client and into the :class:`~nsmass.forecast.store.ResultStore`.

* Deterministic: realisation ``i`` of a configuration is ``fold_in(PRNGKey(seed), i)`` in
  one compiled batch of fixed shape (:func:`~nsmass.inference.montecarlo.campaign_realisations`),
  so a Dask run equals the serial run bit for bit, whatever the workers.
* The JIT compile is paid once per worker and configuration: a worker keeps the last
  configuration's campaign (and its compiled batch), and the task list (configuration by
  configuration) is cut into one contiguous block per worker, which that worker is
  preferred for.  Each task reports whether it compiled.
* Fault tolerant: a task lost with its worker is retried by Dask (``retries``); a chunk is
  written only when complete, so nothing is lost or stored twice, and a rerun computes only
  the missing chunks.
* ``scheduler=None`` starts an embedded ``LocalCluster`` (one single-threaded worker process
  per core, each with XLA's Eigen pool off so the workers do not oversubscribe the cores);
  an address uses that cluster unchanged; ``scheduler="serial"`` runs in this process.
"""

import logging
import os
import sys
import time
from contextlib import contextmanager

from ..errors import InputError

__all__ = ["run_grid", "run_chunk", "dask_client", "SCHEDULER_TIMEOUT_S", "worker_env", "grid_bytes", "require_grid_memory"]

SCHEDULER_TIMEOUT_S = 10.0


def worker_env():
    """Environment of an embedded cluster's worker processes: float64, XLA single-threaded
    (one worker per core), the parent's compilation cache and XLA flags otherwise."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" not in flags:
        flags = (flags + " --xla_cpu_multi_thread_eigen=false").strip()
    env = {"XLA_FLAGS": flags, "JAX_ENABLE_X64": "1", "JAX_PLATFORMS": os.environ.get("JAX_PLATFORMS", "cpu"),
           "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    for k in ("NSMASS_JAX_CACHE", "JAX_DISABLE_MOST_OPTIMIZATIONS"):
        if k in os.environ:
            env[k] = os.environ[k]
    return env


def run_chunk(grid, point, indices):
    """One task: realisations ``indices`` of configuration ``point`` of ``grid``.  Returns
    a dict of the arrays, whether this call compiled the campaign, and its wall time."""
    from ..inference.montecarlo import _make_batch_fn, campaign_task

    spec = grid.campaign(point)
    misses = _make_batch_fn.cache_info().misses
    t0 = time.perf_counter()
    t, f, h = campaign_task(spec, indices, grid.chunk)  # (keeps this process's campaign by digest)
    return {"indices": list(indices), "theta_hat": t, "neg2lnl": f, "curvature": h,
            "compiled": _make_batch_fn.cache_info().misses > misses, "seconds": time.perf_counter() - t0,
            "pid": os.getpid()}


def check_scheduler(address, flag="--scheduler"):
    """Refuse an address that is not a Dask scheduler's (``tcp://host:port``), before anything
    is made; returns it."""
    if address is None or address == "serial":
        return address
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, loc = parse_address(str(address))
        parse_host_port(loc)
    except (ValueError, TypeError) as exc:
        raise InputError(f"{flag} {address!r} is not a Dask scheduler address (e.g. tcp://host:8786): {exc}") from None
    return address


@contextmanager
def dask_client(scheduler=None, workers=None, timeout=SCHEDULER_TIMEOUT_S, quiet=False):
    """A ``distributed.Client``: to ``scheduler`` (an address; refused after ``timeout`` s if
    unreachable), or to an embedded ``LocalCluster`` of ``workers`` processes (default: one
    per core).  Prints the dashboard address of a cluster it starts."""
    from distributed import Client, LocalCluster

    if scheduler:
        check_scheduler(scheduler)
        try:
            client = Client(scheduler, timeout=f"{timeout}s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"could not reach the Dask scheduler at {scheduler} within {timeout:g} s ({exc})") from None
        try:
            yield client
        finally:
            client.close()
        return
    n = int(workers or os.cpu_count() or 1)
    if n < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    import importlib.util

    dash = ":0" if importlib.util.find_spec("bokeh") else None
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, env=worker_env(),
                           dashboard_address=dash, silence_logs=logging.ERROR)
    client = Client(cluster)
    if not quiet:
        where = cluster.dashboard_link if dash else "none (bokeh is not installed: pip install \"bokeh>=3.1\")"
        print(f"nsmass grid: a local Dask cluster of {n} worker process{'' if n == 1 else 'es'}; dashboard: {where}",
              file=sys.stderr)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


TASK_BYTES = 400  # a task tuple, its range and its share of the progress/result bookkeeping
RESULT_BYTES = 64  # one stored realisation (index, theta_hat, -2 ln L, curvature) read back for the summary


def grid_bytes(grid):
    """Memory the task list and the summary's read-back of ``grid`` need [bytes]."""
    n_cfg = len(grid.points())
    return n_cfg * (-(-grid.realizations // grid.chunk) * TASK_BYTES + grid.realizations * RESULT_BYTES)


def require_grid_memory(grid):
    """Refuse a grid whose task list and summary would not fit the memory budget."""
    from ..memory import require_memory

    require_memory(grid_bytes(grid), f"the task list of {len(grid.points())} configurations x {grid.realizations} "
                   f"realisations in chunks of {grid.chunk}", "lower realizations (or raise chunk)")


def _tasks(grid, store):
    """``(point, config digest, indices)`` of every missing chunk, configuration by configuration."""
    require_grid_memory(grid)
    out = []
    n, c = grid.realizations, grid.chunk
    for p in grid.points():
        digest = grid.campaign(p).digest()
        have = store.done(digest)
        for first in range(0, n, c):
            idx = range(first, min(first + c, n))
            if not have.issuperset(idx):
                out.append((p, digest, idx))
    return out


def run_grid(grid, store, *, scheduler=None, workers=None, progress=True, retries=3):
    """Compute every missing chunk of ``grid`` into ``store``.  Returns a dict: ``tasks``
    (computed this run), ``skipped`` (already stored), ``compiles`` (tasks that compiled
    their campaign), ``worker_pids``, ``task_seconds`` (summed in-task time), ``wall_s``."""
    from tqdm.auto import tqdm

    todo = _tasks(grid, store)
    total = len(grid.points()) * -(-grid.realizations // grid.chunk)
    stats = {"tasks": len(todo), "skipped": total - len(todo), "compiles": 0, "worker_pids": set(),
             "task_seconds": 0.0}
    t0 = time.perf_counter()
    bar = tqdm(total=total, initial=total - len(todo), disable=not progress, desc="grid chunks", unit="task")

    def take(res, digest):
        store.write(digest, res["indices"], res["theta_hat"], res["neg2lnl"], res["curvature"])
        stats["compiles"] += int(res["compiled"])
        stats["worker_pids"].add(res["pid"])
        stats["task_seconds"] += res["seconds"]
        bar.update(1)

    try:
        if not todo:
            pass
        elif scheduler == "serial":
            for p, digest, idx in todo:
                take(run_chunk(grid, p, idx), digest)
        else:
            from distributed import as_completed

            with dask_client(scheduler, workers, quiet=not progress) as client:
                # the task list (configuration by configuration) cut into one contiguous block per
                # worker, each block preferred by its worker (a loose restriction: others may take
                # or steal it): a worker compiles only the configurations of its block
                addrs = sorted(client.scheduler_info()["workers"])
                futures = {}
                for k, (p, digest, idx) in enumerate(todo):
                    w = addrs[k * len(addrs) // len(todo)] if addrs else None
                    fut = client.submit(run_chunk, grid, p, idx, key=f"nsmass-grid-{digest}-{idx[0]}",
                                        retries=retries, pure=False, workers=None if w is None else [w],
                                        allow_other_workers=True)
                    futures[fut] = digest
                for fut in as_completed(futures):
                    take(fut.result(), futures[fut])
    finally:
        bar.close()
    stats["wall_s"] = time.perf_counter() - t0
    stats["worker_pids"] = sorted(stats["worker_pids"])
    return stats
