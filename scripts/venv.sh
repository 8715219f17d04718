#!/usr/bin/env bash
# Create or reuse ./.venv and install drive-rl with its pinned dependencies.
# Idempotent: reinstalls only when pyproject.toml changed since the last install.
# Plain venv + pip on purpose: pip finds the local CPU build of torch==2.13.0.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3.11}"
command -v "$PY" >/dev/null 2>&1 || PY=python3
if ! "$PY" -c 'import sys; sys.exit(sys.version_info[:2] < (3, 11))'; then
    echo "drive-rl needs Python >= 3.11 (found $("$PY" --version 2>&1)); set PYTHON=/path/to/python3.11" >&2
    exit 2
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
stamp=.venv/.drive-rl-installed
want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    .venv/bin/python -m pip install --quiet --upgrade pip >/dev/null
    .venv/bin/python -m pip install --quiet -e ".[dev,ray]"  # ray: the --ray tests
    echo "$want" > "$stamp"
fi
.venv/bin/rerun analytics disable >/dev/null 2>&1 || true
