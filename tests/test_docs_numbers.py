"""Numbers quoted in prose in docs/ are the ones their scripts wrote to JSON.

The generated tables are re-rendered in tests/test_docs_tables.py (docs/benchmarks.md links
them and quotes none); the few figures that pages written by hand quote in prose
(docs/observations.md's DM widths, docs/reproduction.md's Table 1) come from
``benchmarks/results/*.json`` or the study pages.  Each quoted figure is listed here with the JSON value it came from and how the page prints it: re-running a
benchmark that moves a number fails this test until the page says the new one."""

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def _value(name, path):
    v = json.loads((RESULTS / f"{name}.json").read_text())
    for k in path.split("/"):
        v = v[k]
    return v


# (results file, key path, how the page prints it)
OBSERVATIONS_MD = [
    ("dm_distances", "n_selected", lambda v: f"the {v} ≥ 5σ parallaxes"),
    ("dm_distances", "ne2025/rms", lambda v: f"σ_ln = {v:.2f} NE2025"),
    ("dm_distances", "ymw16/rms", lambda v: f"{v:.2f} YMW16:"),
]
QUOTED = [("observations", *q) for q in OBSERVATIONS_MD]


@pytest.mark.parametrize("page, name, path, quoted", QUOTED, ids=[f"{pg}:{n}:{p}" for pg, n, p, _ in QUOTED])
def test_pages_quote_the_results(page, name, path, quoted):
    text = " ".join((ROOT / "docs" / f"{page}.md").read_text().split())
    want = " ".join(quoted(_value(name, path)).split())
    assert want in text, f"docs/{page}.md should quote {name}.json's {path} as {want!r}"


def _rows(text, header_start):
    """The body rows (cells) of the markdown table whose header line starts with ``header_start``."""
    lines = text.splitlines()
    i = next(k for k, s in enumerate(lines) if s.startswith(header_start))
    rows = []
    for s in lines[i + 2:]:
        if not s.startswith("|"):
            break
        rows.append([c.strip().replace("−", "-") for c in s.strip("|").split("|")])
    return rows


def test_reproduction_page_quotes_table1_and_the_readings_as_written():
    """docs/reproduction.md's Table 1 is the one `nsmass reproduce table1` wrote
    (docs/reproduction/table1.md), and its readings' errors are those of readings.md, row by row."""
    page = (ROOT / "docs" / "reproduction.md").read_text()
    repro = ROOT / "docs" / "reproduction"
    assert _rows(page, "| θ_E (″) | lens (pix)") == _rows((repro / "table1.md").read_text(), "| θ_E (″) | lens (pix)")
    quoted = _rows(page, "| reading | nsmass −/+")
    written = _rows((repro / "readings.md").read_text(), "| reading | median")
    assert [r[1].split(" (")[0] for r in quoted] == [r[2] for r in written]

