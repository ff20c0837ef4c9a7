"""Benchmark: the test suite's CPU and wall time from a fresh clone, with the README's two
commands exactly as written.

    .venv/bin/python benchmarks/suite_time.py [--repo PATH] [--note TEXT]

Clones the repository's committed HEAD into a temporary folder, reads the two ``bash`` blocks
of the README's "Install and run" section (read, not retyped: what a newcomer runs) and runs
them one after the other in the clone, each timed by the wall clock and by the CPU of its
whole process tree (``getrusage(RUSAGE_CHILDREN)``: user + sys, the notebooks' kernels, the
CLI children and the Dask workers included).  ``PYTEST_ADDOPTS=--durations=15`` only adds the
slowest tests to pytest's report.  Appends a row to ``benchmarks/results/suite_time.json`` and
rewrites ``benchmarks/results/suite_time.md`` (docs/development.md links it).  The project's
target: the suite within 10 min of CPU on its 2-core machine, whose speed varies with the hour
(the same code has measured 8.6 and 13.8 CPU-min in one evening), so only rows of the same hour
compare.
"""

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def readme_commands(readme):
    """The ``bash`` blocks of the README's "Install and run" section, in order."""
    text = Path(readme).read_text()
    m = re.search(r"^## Install and run.*?$(.*?)^## ", text, re.S | re.M)
    if not m:
        raise SystemExit(f"{readme}: no '## Install and run' section")
    blocks = re.findall(r"```bash\n(.*?)```", m.group(1), re.S)
    if len(blocks) != 2:
        raise SystemExit(f"{readme}: expected the two commands of 'Install and run', found {len(blocks)} blocks")
    return [b.strip() for b in blocks]


def timed(cmd, cwd, env):
    """``(rc, wall_s, user_s, sys_s, output)`` of ``bash -c cmd``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.time()
    p = subprocess.run(["bash", "-c", cmd], cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.time() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return p.returncode, wall, after.ru_utime - before.ru_utime, after.ru_stime - before.ru_stime, p.stdout + p.stderr


def pytest_summary(output):
    """``(passed, failed, skipped, slowest)`` from pytest's report."""
    counts = {}
    tail = [s for s in output.splitlines() if re.match(r"^=+ .*\d+ (passed|failed).* in ", s)]
    for n, what in re.findall(r"(\d+) (passed|failed|skipped|error)", tail[-1] if tail else ""):
        counts[what] = int(n)
    slowest = [s.strip() for s in output.splitlines() if re.match(r"^\s*\d+\.\d+s (call|setup|teardown) ", s)][:15]
    return counts.get("passed", 0), counts.get("failed", 0) + counts.get("error", 0), counts.get("skipped", 0), slowest


def measure(repo, note=""):
    with tempfile.TemporaryDirectory() as tmp:
        clone = Path(tmp) / "clone"
        subprocess.run(["git", "clone", "-q", str(repo), str(clone)], check=True)
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=clone, capture_output=True, text=True,
                                check=True).stdout.strip()
        demo_cmd, test_cmd = readme_commands(clone / "README.md")
        env = {k: v for k, v in os.environ.items() if not k.startswith(("VIRTUAL_ENV", "PYTHONPATH", "XLA_", "JAX_"))}
        when = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M")
        d_rc, d_wall, d_user, d_sys, d_out = timed(demo_cmd, clone, env)
        t_rc, t_wall, t_user, t_sys, t_out = timed(test_cmd, clone, env | {"PYTEST_ADDOPTS": "--durations=15"})
        passed, failed, skipped, slowest = pytest_summary(t_out)
        if t_rc:
            print(t_out[-6000:], file=sys.stderr)
    return {"commit": commit, "when_utc": when, "measured_by": "benchmarks/suite_time.py", "note": note,
            "demo": {"command": demo_cmd, "rc": d_rc, "wall_s": round(d_wall, 1), "user_s": round(d_user, 1),
                     "sys_s": round(d_sys, 1)},
            "suite": {"command": test_cmd, "rc": t_rc, "wall_s": round(t_wall, 1), "user_s": round(t_user, 1),
                      "sys_s": round(t_sys, 1), "passed": passed, "failed": failed, "skipped": skipped,
                      "slowest": slowest}}


def markdown(rows):
    """``suite_time.md`` from the rows of ``suite_time.json``."""
    lines = ["# The test suite's time from a fresh clone", "",
             "Written by `benchmarks/suite_time.py` (do not edit by hand): the README's two commands exactly as "
             "written, in a fresh clone, on this project's shared 2-core machine. CPU = user + sys of the whole "
             "process tree of the test command (set-up included, a no-op once the demo made `.venv`). Target: "
             "<= 10 min of CPU. The machine's speed varies with the hour (up to ~1.6x for the same code), so "
             "only rows of the same hour compare. Rows marked *by hand* were measured with `/usr/bin/time -v` "
             "before this script existed and are transcribed from the earlier docs.", "",
             "| commit | when (UTC) | tests passed (failed) | suite CPU [min] (user + sys [s]) | suite wall [min] "
             "| demo wall [s] | measured |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        s, d = r["suite"], r["demo"]
        cpu = (s["user_s"] + s["sys_s"]) / 60
        failed = f" ({s['failed']})" if s.get("failed") else ""
        demo = "" if d.get("wall_s") is None else f"{d['wall_s']:.0f}"
        how = "script" if r["measured_by"] == "benchmarks/suite_time.py" else "*by hand*"
        wall = "" if s.get("wall_s") is None else f"{s['wall_s'] / 60:.1f}"
        note = f"; {r['note']}" if r.get("note") else ""
        lines.append(f"| {r['commit']} | {r['when_utc']} | {s['passed']}{failed} | {cpu:.1f} ({s['user_s']:.0f} + "
                     f"{s['sys_s']:.0f}) | {wall} | {demo} | {how}{note} |")
    last = next((r for r in reversed(rows) if r["measured_by"] == "benchmarks/suite_time.py"), None)
    if last and last["suite"]["slowest"]:
        lines += ["", f"Slowest tests of the last scripted run ({last['commit']}, wall):", ""]
        lines += [f"    {s}" for s in last["suite"]["slowest"]]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repo", default=str(ROOT), help="repository to clone (default: this checkout)")
    ap.add_argument("--note", default="", help="a few words on the conditions (e.g. 'machine shared with a study')")
    a = ap.parse_args()
    path = RESULTS / "suite_time.json"
    rows = json.loads(path.read_text()) if path.exists() else []
    row = measure(a.repo, a.note)
    rows.append(row)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rows, indent=1) + "\n")
    tmp.replace(path)
    (RESULTS / "suite_time.md").write_text(markdown(rows))
    print(json.dumps(row, indent=1))
    sys.exit(row["suite"]["rc"] or row["demo"]["rc"])
