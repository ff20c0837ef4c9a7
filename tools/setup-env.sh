#!/usr/bin/env bash
# Create (or refresh) the project's virtual environment .venv from environment.lock.
# Idempotent: does nothing when .venv already matches the lock file.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
stamp=.venv/.nsmass-lock-sha256
want=$(sha256sum environment.lock pyproject.toml | sha256sum | cut -d' ' -f1)
if [ -x .venv/bin/python ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
echo "setting up .venv from environment.lock ..." >&2
"$PY" -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check --require-hashes --no-deps -r environment.lock
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
.venv/bin/python -c "import nsmass, jax, numpy, scipy, astropy" >/dev/null
echo "$want" > "$stamp"
echo ".venv ready" >&2
