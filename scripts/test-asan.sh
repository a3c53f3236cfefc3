#!/usr/bin/env bash
# make test-asan: runs every test suite of an ASan + UBSan build (-DVOLTREE_SANITIZE=ON)
# under ctest, as make test does. The daemons and tools the integration tests start are
# the same sanitized binaries, so a finding in voltreed fails its test too. UBSan stops at
# the first error (-fno-sanitize-recover). Leak checks are on, except for the GL suites
# (render, compare, view: tests/CMakeLists.txt), where Mesa's llvmpipe keeps allocations
# until exit.
#
# usage: scripts/test-asan.sh [BUILD_DIR]     (default: build-asan)
set -euo pipefail
cd "$(dirname "$0")/.."
build=${1:-build-asan}
# quarantine_size_mb=8: ASan's default 256 MiB quarantine of freed memory shows up in RSS,
# and Limits.ClientsThatNeverReadDoNotGrowTheDaemon bounds the daemon's RSS (370 MiB with
# the default, 141 MiB with 8, the bound is 160 MiB above the start).
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=0:quarantine_size_mb=8}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
start=$(date +%s)
status=0
(cd "$build" && ctest --output-on-failure -j 2) || status=$?
echo "test-asan: $(( $(date +%s) - start )) s of tests; load average $(cut -d' ' -f1-3 /proc/loadavg)"
exit $status
