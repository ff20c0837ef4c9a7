"""Programs compiled ahead, in one background thread, while the caller computes.

A default scan compiles several large programs one after another (the fit's solve among
them): ~0.7 s each on this project's 2-core machine, while one likelihood build keeps about
one core busy.  :func:`start` lowers and compiles a
jitted function for given arguments (their shapes and dtypes: ``jax.ShapeDtypeStruct`` or
arrays) in a background thread, so that its first call finds it compiled; :func:`wait`,
called just before that first call, blocks until it is, so a program is never compiled
twice.  A failed compilation is dropped here: the real call compiles again and raises
where it always did.  Callers start only programs they will call (never a guess whose loss
would cost CPU for nothing).
"""

import threading
from concurrent.futures import ThreadPoolExecutor

__all__ = ["start", "wait", "discard", "pending"]

_LOCK = threading.Lock()
_PENDING = {}
_POOL = []


def _pool():
    if not _POOL:
        _POOL.append(ThreadPoolExecutor(1, thread_name_prefix="nsmass-compile"))
    return _POOL[0]


def _compile(fn, args, kwargs):
    fn.lower(*args, **kwargs).compile()


def start(key, fn, *args, **kwargs):
    """Compile the jitted ``fn`` for ``args``/``kwargs`` in the background under ``key``
    (hashable; a key already pending is left alone)."""
    with _LOCK:
        if key not in _PENDING:
            _PENDING[key] = _pool().submit(_compile, fn, args, kwargs)


def wait(key):
    """Block until the program started under ``key`` (if any) is compiled; forget it."""
    with _LOCK:
        f = _PENDING.pop(key, None)
    if f is not None:
        f.exception()  # (an error is the real call's to raise)


def discard(which):
    """Forget the keys for which ``which(key)`` is true (their compilation, if running, ends
    on its own: nothing will call them)."""
    with _LOCK:
        for key in [k for k in _PENDING if which(k)]:
            del _PENDING[key]


def pending():
    """Keys still compiling or not yet waited for (tests)."""
    with _LOCK:
        return list(_PENDING)
