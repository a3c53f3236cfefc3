#!/usr/bin/env bash
# make fuzz: seeds the corpora from real traffic and files (make_seeds), then runs each
# libFuzzer target for FUZZ_SECONDS (default 60) and prints execs, coverage and findings
# with the load average. A crash, leak, timeout or out-of-memory leaves its input in
# BUILD/artifacts/ and makes the run fail; reproduce with `BUILD/fuzz/TARGET FILE`, fix it,
# add a test, and keep the input in fuzz/regressions/TARGET-NAME.
#
# FUZZ_RUNS=N runs each target for N executions instead (no time limit): the campaign of
# issue 17 is FUZZ_RUNS=10000000.
#
# usage: fuzz/run.sh [BUILD_DIR] [SECONDS] [TARGET...]
set -uo pipefail
cd "$(dirname "$0")/.."
build=${1:-build-fuzz}
seconds=${2:-${FUZZ_SECONDS:-60}}
shift $(( $# > 2 ? 2 : $# ))
targets=("$@")
((${#targets[@]})) || targets=(fuzz_wire fuzz_server fuzz_store_values fuzz_tf_json fuzz_readers)

seeds=$build/seeds corpus=$build/corpus artifacts=$build/artifacts
mkdir -p "$corpus" "$artifacts"
"$build/fuzz/make_seeds" "$PWD" "$seeds" || exit 1

limit="-max_total_time=$seconds"
if [[ -n ${FUZZ_RUNS:-} ]]; then limit="-runs=$FUZZ_RUNS"; fi
printf '%-18s %8s %12s %10s %8s %8s  %s\n' target seconds execs execs/s cov corpus result
failed=0
for t in "${targets[@]}"; do
  mkdir -p "$corpus/$t" "$seeds/$t"
  # Every input a run found once (fuzz/regressions/TARGET-*) is run again first.
  for f in fuzz/regressions/"$t"-*; do [[ -f $f ]] && cp "$f" "$seeds/$t/"; done
  log=$build/$t.log
  t0=$(date +%s)
  # Leaks are findings too; stdin at /dev/null so that a header naming /dev/stdin ends.
  ASAN_OPTIONS=detect_leaks=1:allocator_may_return_null=1 UBSAN_OPTIONS=print_stacktrace=1 \
    "$build/fuzz/$t" $limit -timeout=10 -rss_limit_mb=2048 \
    -print_final_stats=1 -artifact_prefix="$artifacts/$t-" "$corpus/$t" "$seeds/$t" \
    </dev/null >"$log" 2>&1
  rc=$?
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  cov=$(grep -oE 'cov: [0-9]+' "$log" | tail -1 | cut -d' ' -f2)
  files=$(find "$corpus/$t" -type f | wc -l)
  result=ok
  if ((rc != 0)); then
    result="FINDING (exit $rc): $(grep -m1 -E 'ERROR|runtime error|Timeout|out-of-memory' "$log" | cut -c1-120); log $log"
    failed=1
  fi
  printf '%-18s %8s %12s %10s %8s %8s  %s\n' "$t" "$(( $(date +%s) - t0 ))" "${execs:-?}" "${rate:-?}" \
    "${cov:-?}" "$files" "$result"
done
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)"
exit $failed
