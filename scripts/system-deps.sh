#!/usr/bin/env bash
# Debian packages the test suite needs beyond the Python venv:
#   mesa-vulkan-drivers  software Vulkan (lavapipe) for Rerun's headless viewer (screenshots)
# Idempotent: does nothing when they are installed; runs `apt-get update` only when one is
# missing. Needs root (or sudo) only in that case.
set -euo pipefail

PACKAGES=(mesa-vulkan-drivers)

missing=()
for package in "${PACKAGES[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$package")
    fi
done
if [ ${#missing[@]} -eq 0 ]; then
    exit 0
fi

if [ "$(id -u)" -eq 0 ]; then
    as_root=()
elif command -v sudo >/dev/null 2>&1; then
    as_root=(sudo)
else
    echo "system-deps: missing ${missing[*]}; run as root: apt-get install -y ${missing[*]}" >&2
    exit 1
fi

echo "system-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
"${as_root[@]}" apt-get update -qq
"${as_root[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
