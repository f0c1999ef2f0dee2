#!/usr/bin/env bash
# Disk size of a fresh virtual environment with gridvision's core, then with each extra added
# in turn (docs/guide/dependencies.md).  Usage: bash benchmarks/install_sizes.sh [REPO]
# (needs the package index; takes a few minutes).  Sizes are `du -sm` of the venv, MB.
set -euo pipefail
repo=$(cd "${1:-$(dirname "$0")/..}" && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3 -m venv "$tmp/venv"
size() { du -sm "$tmp/venv" | cut -f1; }
base=$(size)
"$tmp/venv/bin/pip" install -q "$repo" >/dev/null
core=$(size)
echo "empty venv: $base MB; core (pip install gridvision): $core MB"
prev=$core
for extra in render plots parquet cluster live; do
  "$tmp/venv/bin/pip" install -q "$repo[$extra]" >/dev/null
  now=$(size)
  echo "+ $extra: $((now - prev)) MB (total $now MB)"
  prev=$now
done
