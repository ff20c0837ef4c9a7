"""The dense path's normal equations, kept by geometry, image and theta_E.

A dense likelihood build (:class:`~nsmass.inference.fit.LensLikelihood`, ``method="direct"``)
is its design through the telescope and ``(A, P, d'Wd) = (L'WL, L'Wd, d'Wd)``; the prior
enters only the solve.  Likelihoods of one geometry and image share the normal equations
whatever their prior, so a fit made again with a new prior (the source model's prior again at
the fitted theta_E) solves them again instead of building the design again (a build of 496
shapelets on a 71 x 71 image through an AO PSF: ~0.8 s; its solve ~10 ms).
"""

import hashlib
import threading
from collections import OrderedDict

import numpy as np

__all__ = ["NormalCache", "NORMALS", "NORMAL_CACHE_BYTES", "data_key"]

NORMAL_CACHE_BYTES = 2**28  # 256 MB: ~128 theta_E of 496 shapelets


class NormalCache:
    """Values by key, the least recently used first out beyond ``max_bytes`` (a value is a
    tuple of arrays; one larger than the whole cache is returned and not kept)."""

    def __init__(self, max_bytes):
        self.max_bytes = int(max_bytes)
        self._store = OrderedDict()
        self.nbytes = 0
        self._lock = threading.Lock()  # builds run side by side (inference.parallel); make() outside it

    @staticmethod
    def _size(v):
        return sum(int(np.prod(x.shape)) * x.dtype.itemsize for x in v)

    def __len__(self):
        return len(self._store)

    def __contains__(self, key):
        return key in self._store

    def get(self, key, make):
        """The value of ``key``; ``make()`` computes (and the cache keeps) it on a miss."""
        with self._lock:
            hit = self._store.get(key)
            if hit is not None:
                self._store.move_to_end(key)
                return hit
        v = make()
        n = self._size(v)
        with self._lock:
            if n <= self.max_bytes and key not in self._store:
                self._store[key] = v
                self.nbytes += n
                while self.nbytes > self.max_bytes:
                    self.nbytes -= self._size(self._store.popitem(last=False)[1])
        return v

    def keys(self):
        with self._lock:
            return list(self._store)

    def clear(self):
        with self._lock:
            self._store.clear()
            self.nbytes = 0


NORMALS = NormalCache(NORMAL_CACHE_BYTES)  # the one every dense likelihood uses


def data_key(*arrays):
    """A digest of the data arrays (part of the key: equal images share their normal equations)."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(str((a.shape, a.dtype.str)).encode())
        h.update(a.tobytes())
    return h.digest()
