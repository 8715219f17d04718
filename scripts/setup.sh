#!/usr/bin/env bash
# One-step setup: the local virtual environment (./.venv) and, where we are root on Debian,
# the system packages the viewer screenshots need (a software Vulkan driver). Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/venv.sh
if [ -x scripts/system-deps.sh ]; then
    ./scripts/system-deps.sh
fi
