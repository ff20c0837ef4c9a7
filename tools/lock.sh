#!/usr/bin/env bash
# Regenerate environment.lock with uv (hashes, Python 3.11, manylinux x86_64).
# The current pins are passed as constraints, so adding a dependency never silently
# moves the others; delete a line from environment.lock first to let that package move.
# lenstronomy (the cross-code check) is part of the test extra, so benchmarks and tests
# install from the same lock.
set -euo pipefail
cd "$(dirname "$0")/.."
grep -E '^[a-z0-9]' environment.lock | sed 's/ \\$//' > /tmp/nsmass-constraints.txt
uv pip compile pyproject.toml tools/requirements-build.in --extra test --generate-hashes \
  -c /tmp/nsmass-constraints.txt --python-version 3.11 --python-platform x86_64-manylinux_2_28 -o environment.lock
