"""Rewrite the tables of every stored ``nsmass reproduce realgal`` run with the shipped calibration.

    .venv/bin/python benchmarks/retabulate_realgal.py [FOLDER ...]

After ``benchmarks/calibrate_source_systematic.py`` changes ``source_systematic.json``, each run's
``realgal.md`` (its paragraph on the shipped factors: coverage and mean pull in sigma_total) and
the ``summary`` of its ``realgal.json`` are stale.  This renders them again from the run's own
rows (:func:`nsmass.studies.realgal.realgal_markdown`, what the study writes when it finishes);
no image is fitted again, the rows and the figure are kept.  Default: every ``realgal.json``
under ``docs/reproduction``.
"""

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPRO = ROOT / "docs" / "reproduction"


def main(argv=None):
    from nsmass.observation.io import atomic_write_text, write_json
    from nsmass.studies.realgal import PHOTONS, realgal_markdown

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="*", type=Path, help="run folders (default: every one in docs/reproduction)")
    a = ap.parse_args(argv)
    folders = a.folders or sorted(p.parent for p in REPRO.rglob("realgal.json"))
    for d in folders:
        path = Path(d) / "realgal.json"
        j = json.loads(path.read_text())
        md, summary = realgal_markdown(j["rows"], j["quick"], j["seed"], j.get("photons", PHOTONS))
        changed = md != (Path(d) / "realgal.md").read_text()
        atomic_write_text(Path(d) / "realgal.md", md)
        write_json(path, j | {"summary": summary})
        print(f"{d}: {'rewritten' if changed else 'unchanged'}")


if __name__ == "__main__":
    main()
