#!/usr/bin/env bash
# Refresh requirements.lock: install mapdiag with the newest versions its ranges allow into a
# throw-away environment and freeze it. Run `make test` afterwards; commit the lock only if it
# passes (that is how the pinned tools are kept current).
set -euo pipefail
cd "$(dirname "$0")/.."
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
python3 -m venv "$tmp/venv"
pip="$tmp/venv/bin/python -m pip"
$pip install -q --upgrade pip >/dev/null
$pip install -q torch==2.14.1 torchvision==0.29.1
$pip install -q -e ".[dev]"
{
  head -n 3 requirements.lock
  $pip freeze --exclude-editable | grep -v '^-e'
} > "$tmp/lock"
mv "$tmp/lock" requirements.lock
echo "lock: requirements.lock refreshed; now run make test"
