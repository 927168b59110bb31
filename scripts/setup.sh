#!/usr/bin/env bash
# Idempotent set-up on a fresh Debian machine: system libraries, a virtual environment,
# the pinned torch pair that these machines hold locally, and mapdiag itself (editable).
# Usage: scripts/setup.sh [VENV_DIR]
set -euo pipefail
venv="${1:-.venv}"
cd "$(dirname "$0")/.."

# open3d links libusb-1.0 and libgomp; the report's browser check uses Debian's chromium.
apt_pkgs=(libusb-1.0-0 libgomp1 chromium chromium-driver fonts-dejavu-core)
missing=()
for p in "${apt_pkgs[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" -eq 0 ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
  elif command -v sudo >/dev/null 2>&1; then
    sudo apt-get update -qq
    sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
  else
    echo "setup: please install the Debian packages: ${missing[*]}" >&2
    exit 1
  fi
fi

[ -x "$venv/bin/python" ] || python3 -m venv "$venv"
pip="$venv/bin/python -m pip"
$pip install -q --upgrade pip >/dev/null
# The pair that lies on these machines' disk (other versions download gigabytes).
$pip install -q torch==2.14.1 torchvision==0.29.1
$pip install -q -e ".[dev]"
"$venv/bin/python" -m ipykernel install --sys-prefix --name python3 >/dev/null
echo "setup: ready ($venv)"
