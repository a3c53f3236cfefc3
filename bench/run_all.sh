#!/usr/bin/env bash
# make bench: every module's benchmark in turn; each prints its own table.
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${1:-build}
for b in bench/*/run.sh; do
  echo "=== $b"
  bash "$b" "$BUILD"
done
