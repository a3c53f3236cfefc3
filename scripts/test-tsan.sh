#!/usr/bin/env bash
# make test-tsan: the suites where threads and processes meet (daemon, client, integration)
# of a ThreadSanitizer build (-DVOLTREE_TSAN=ON), under ctest as make test runs them, and
# the render tests of the code that runs threads of its own (the viewer's background errors
# in FramePipeline, the threaded bounds' pass of LazyErrors). The
# voltreed and voltree those tests start are the same instrumented binaries, so a race in
# the daemon fails its test too (halt_on_error: the first report ends the process with 66).
#
# usage: scripts/test-tsan.sh [BUILD_DIR]     (default: build-tsan)
set -euo pipefail
cd "$(dirname "$0")/.."
build=${1:-build-tsan}
export TSAN_OPTIONS=${TSAN_OPTIONS:-halt_on_error=1:exitcode=66:second_deadlock_stack=1:suppressions=$PWD/scripts/tsan.supp}
# Left out: Limits.ClientsThatNeverReadDoNotGrowTheDaemon bounds the daemon's RSS (160 MiB
# above its start), and ThreadSanitizer's shadow memory alone exceeds that (278 MiB of
# RssAnon for the same 60 clients); the plain and ASan runs keep it.
exclude=${TSAN_EXCLUDE:-^Limits\.ClientsThatNeverReadDoNotGrowTheDaemon$}
start=$(date +%s)
status=0
(cd "$build" && ctest --output-on-failure -j 2 -L "^(daemon_tests|client_tests|integration_tests)$" -E "$exclude") || status=$?
(cd "$build" && ctest --output-on-failure -j 2 -L "^render_tests$" -R "^(LazyErrors|FramePipeline)\.") || status=$?
echo "test-tsan: $(( $(date +%s) - start )) s of tests; load average $(cut -d' ' -f1-3 /proc/loadavg)"
exit $status
