"""The ATNF pulsar catalogue, read once: a local ``psrcat.db`` or psrqpy online.

One reader and one parameter list for every use: the survey's pulsar table
(:mod:`nsmass.survey.pulsars`) and a lens's ephemeris (:mod:`nsmass.observation.ephemeris`).
"""

import warnings
from functools import lru_cache
from pathlib import Path

from ..errors import InputError

__all__ = ["PARAMS", "query_atnf", "read_psrcat", "catalogue"]

# every parameter nsmass reads: positions and their epoch, proper motions, parallax, DM and the
# catalogue's distances, associations (globular clusters)
PARAMS = ("PSRJ", "PSRB", "RAJ", "DECJ", "PMRA", "PMDEC", "POSEPOCH", "PX", "DM", "DIST_DM", "DIST", "ASSOC")


def query_atnf():
    """psrqpy's ``QueryATNF``, imported so that the warning display survives it (psrqpy pulls
    in mwprop, whose import replaces ``warnings.showwarning`` with a print to stdout -- which
    would land in a command's JSON)."""
    with warnings.catch_warnings():  # restores showwarning on exit
        from psrqpy import QueryATNF
    return QueryATNF


def read_psrcat(psrcat, params=PARAMS):
    """The raw psrqpy table of ``params`` from a local ``psrcat.db`` file (checked)."""
    QueryATNF = query_atnf()
    path = Path(psrcat)
    if not path.exists():
        raise InputError(f"no psrcat database at {path}")
    held = _held(path)
    params = [p for p in params if p in held or p == "PSRJ"]  # (psrqpy refuses a parameter the file lacks)
    try:
        with warnings.catch_warnings():
            # psrqpy 1.3 calls a pandas API that pandas 3 deprecates; not ours to fix
            warnings.filterwarnings("ignore", message=".*inplace keyword.*")
            raw = QueryATNF(params=list(params), loadfromdb=str(path)).table
    except Exception as exc:  # psrqpy raises bare Exceptions on bad files
        raise InputError(f"{path} could not be read as a psrcat database: {exc}") from exc
    if len(raw) == 0 or "PSRJ" not in raw.colnames:
        raise InputError(f"{path} could not be read as a psrcat database: no pulsars found")
    return raw


def _held(path):
    """The parameter names a ``psrcat.db`` holds: each line's first word (``@`` ends a record)."""
    try:
        with open(path, errors="replace") as fh:
            return {line.split(None, 1)[0] for line in fh if line.strip() and line[0] not in "#@"}
    except OSError as exc:
        raise InputError(f"{path} could not be read as a psrcat database: {exc}") from exc


@lru_cache(maxsize=4)
def catalogue(path=None):
    """The catalogue's table of :data:`PARAMS`, read once per file and session (psrqpy
    parses the whole database, ~1 s); ``path`` None: online (psrqpy's download)."""
    if path is not None:
        return read_psrcat(path)
    return query_atnf()(params=list(PARAMS)).table  # pragma: no cover - needs the network
