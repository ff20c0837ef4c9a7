"""Where a grid's realisations live: one Parquet file per finished chunk.

``DIR/grid.json`` names the grid (its digest and specification); ``DIR/results/<config
digest>/<first>-<last>.parquet`` holds realisations ``first..last`` of one configuration
(columns ``config``, ``index``, ``theta_hat``, ``neg2lnl``, ``curvature``), each written to a
temporary name and renamed (atomic), so a chunk is either there whole or not at all.  A
rerun reads what is there and computes only what is missing; a folder holding another
grid's results is refused.
"""

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..observation.io import atomic_file

__all__ = ["ResultStore", "COLUMNS"]

COLUMNS = ("config", "index", "theta_hat", "neg2lnl", "curvature")


class ResultStore:
    """The results folder of one grid (``spec``: a :class:`~nsmass.forecast.spec.GridSpec`)."""

    def __init__(self, out, spec):
        from ..observation.io import write_json

        self.out = Path(out)
        if self.out.exists() and not self.out.is_dir():
            raise InputError(f"--out {self.out} exists and is not a folder")
        manifest = self.out / "grid.json"
        digest = spec.digest()
        if manifest.exists():
            try:
                old = json.loads(manifest.read_text())
            except (OSError, ValueError) as exc:
                raise InputError(f"{manifest} is not a grid manifest ({exc}): use another --out") from None
            if old.get("digest") != digest:
                raise InputError(f"{self.out} holds the results of a different grid (digest {old.get('digest')}, "
                                 f"this one {digest}): use another --out, or the same spec")
        elif self.out.exists() and any(self.out.iterdir()):
            raise InputError(f"{self.out} is not empty and holds no grid: use an empty or new folder")
        self.out.mkdir(parents=True, exist_ok=True)
        write_json(manifest, {"digest": digest, "spec": spec.to_dict()})
        self.spec = spec

    def _dir(self, config):
        return self.out / "results" / config

    def chunk_path(self, config, first, last):
        return self._dir(config) / f"{first:07d}-{last:07d}.parquet"

    def done(self, config):
        """The realisation indices of ``config`` already stored."""
        d = self._dir(config)
        if not d.is_dir():
            return set()
        idx = set()
        for p in d.glob("*.parquet"):
            try:
                a, b = (int(s) for s in p.stem.split("-"))
            except ValueError:
                continue
            idx.update(range(a, b + 1))
        return idx

    def write(self, config, indices, theta_hat, neg2lnl, curvature):
        """One finished chunk (contiguous ``indices``), atomically."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        indices = np.asarray(indices, np.int64)
        table = pa.table({"config": pa.array([config] * indices.size), "index": indices,
                          "theta_hat": np.asarray(theta_hat, float), "neg2lnl": np.asarray(neg2lnl, float),
                          "curvature": np.asarray(curvature, float)})
        path = self.chunk_path(config, int(indices.min()), int(indices.max()))
        with atomic_file(path) as tmp:
            pq.write_table(table, tmp)
        return path

    def read(self, config, n=None):
        """``(index, theta_hat, neg2lnl, curvature)`` arrays of ``config``, sorted by index,
        the first ``n`` realisations (all stored ones when None)."""
        import pyarrow.parquet as pq

        parts = sorted(self._dir(config).glob("*.parquet"))
        if not parts:
            return tuple(np.zeros(0) for _ in range(4))
        t = [pq.read_table(p) for p in parts]
        cols = [np.concatenate([x[c].to_numpy() for x in t]) for c in COLUMNS[1:]]
        order = np.argsort(cols[0], kind="stable")
        cols = [c[order] for c in cols]
        if len(np.unique(cols[0])) != len(cols[0]):
            raise InputError(f"{self._dir(config)} holds a realisation twice: the store is damaged")
        if n is not None:
            keep = cols[0] < n
            cols = [c[keep] for c in cols]
        return tuple(cols)
