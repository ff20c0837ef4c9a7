"""Writing a benchmark's results (not a benchmark itself): its JSON and, beside it, the table
its ``markdown()`` renders from that JSON -- what tests/test_docs_tables.py renders again."""

import json
from pathlib import Path

from nsmass.observation.io import atomic_write_text


def write_results(path, res, markdown):
    """``res`` as JSON at ``path`` and ``markdown(res)`` at ``path`` with ``.md``, each written
    atomically; the table is printed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(res, indent=2) + "\n")
    text = markdown(res)
    atomic_write_text(path.with_suffix(".md"), text)
    print(text)
