#!/usr/bin/env bash
# Regenerate environment.lock (and the benchmark-only benchmarks/bench.lock) with uv.
set -euo pipefail
cd "$(dirname "$0")/.."
uv pip compile pyproject.toml tools/requirements-build.in --extra test --generate-hashes \
  --python-version 3.11 --python-platform x86_64-manylinux_2_28 -o environment.lock
grep -E '^[a-z0-9]' environment.lock | sed 's/ \\$//' > /tmp/nsmass-constraints.txt
uv pip compile benchmarks/requirements-bench.in -c /tmp/nsmass-constraints.txt --generate-hashes \
  --python-version 3.11 --python-platform x86_64-manylinux_2_28 -o benchmarks/bench.lock
