#!/usr/bin/env bash
# voltreed benchmarks (issue 4), side by side in one run, printed as tables (see
# bench/daemon/daemon_bench.cc for what each table measures):
#   A. warm acquire of a 1000-block cut, p50/p99     B. throughput with 1,2,4,8 clients
#   C. miss path MB/s per worker                      D. against redis-server and memcached
#   E. streaming cuts: a full-resolution cut larger than the cache (stream.sh)
# Data: the CT imported with 16^3 blocks (2,341 nodes: the 1000-block cut, 11.7 KB blocks),
# the CT with 32^3 blocks (78.6 KB blocks) for D again, and a synthetic 512^3 noise volume
# (4,681 nodes of 32^3) for the miss path.
#
# usage: bench/daemon/run.sh [BUILD_DIR]     (default: build)
#   WORK=/tmp/voltree-bench-daemon   scratch folder, deleted at the end
#   SECONDS_PER_CELL=2   CLIENTS=1,2,4,8   WORKERS=1,2
#   MISS_ONLY=1   table C alone, on the noise volume and on the CT with 32^3 blocks
#   CLASSES=1     slot size classes: F and C with the u8 noise store alone and beside an f32
#                 store; BEFORE=DIR (a voltreed and voltree_bench_daemon of main) runs the same
#                 cases with those first
#   VOLTREED=PATH another voltreed binary (a build before a change: same bench, same data)
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$root/build}
V=$build/tools/voltree
D=${VOLTREED:-$build/daemon/voltreed}
B=$build/bench/daemon/voltree_bench_daemon
WORK=${WORK:-/tmp/voltree-bench-daemon}
SECS=${SECONDS_PER_CELL:-2}
CLIENTS=${CLIENTS:-1,2,4,8}
WORKERS=${WORKERS:-1,2}
for b in "$V" "$D" "$B"; do
  [[ -x $b ]] || { echo "run.sh: $b not built (ninja -C $build voltree voltreed voltree_bench_daemon)" >&2; exit 1; }
done
ct=$root/data/samples/cranium.raw
[[ -f $ct ]] || { echo "run.sh: $ct missing (scripts/fetch-samples.sh)" >&2; exit 1; }
rm -rf "$WORK"
mkdir -p "$WORK"
trap 'rm -rf "$WORK"' EXIT

echo "# voltreed benchmarks"
echo
echo "machine: $(nproc) cores, $(awk '/MemTotal/ {printf "%.0f GiB", $2/1048576}' /proc/meminfo), $(uname -r); $(date -u +%Y-%m-%d)"
"$V" import "$ct" --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5 --block 16 -q -o "$WORK/ct16.voltree" >/dev/null
"$V" import "$ct" --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5 --block 32 -q -o "$WORK/ct32.voltree" >/dev/null
"$V" synth noise --dims 512x512x512 -q -o "$WORK/noise512.raw" >/dev/null
"$V" import "$WORK/noise512.raw" --dims 512x512x512 --type u8 -q -o "$WORK/noise512.voltree" >/dev/null
rm -f "$WORK/noise512.raw"

if [[ ${CLASSES:-0} == 1 ]]; then
  # Slot size classes (issue 16 item 3): the u8 noise store served alone and beside an f32
  # store (157,216-byte blocks, 4x the u8 ones), before (BEFORE=DIR holding a voltreed and
  # voltree_bench_daemon of main) and after, in one run: blocks held in --mem 64M (F) and
  # the miss path (C).
  "$V" synth noise --dims 256x256x256 --type f32 -q -o "$WORK/noisef32.raw" >/dev/null
  "$V" import "$WORK/noisef32.raw" --dims 256x256x256 --type f32 -q -o "$WORK/noisef32.voltree" >/dev/null
  rm -f "$WORK/noisef32.raw"
  mem=$((64 << 20))
  if [[ -n ${BEFORE:-} ]]; then
    echo
    echo "# before: $BEFORE/voltreed"
    echo
    echo "## F. blocks of noise512 (u8) held in --mem 64 MiB: the slots of the daemon's segment (its log)"
    echo
    echo "| served | slots (one size) | slot bytes |"
    echo "|---|---|---|"
    for served in alone beside; do
      stores=("$WORK/noise512.voltree")
      [[ $served == beside ]] && stores+=("$WORK/noisef32.voltree")
      "$BEFORE/voltreed" --socket "$WORK/before.sock" --mem $mem --disk 0 --no-prefault \
        --no-prefetch "${stores[@]}" >"$WORK/before-$served.log" 2>&1 &
      pid=$!
      for _ in $(seq 100); do grep -q "slots of" "$WORK/before-$served.log" && break; sleep 0.1; done
      kill "$pid"; wait "$pid" || true
      line=$(grep -o "[0-9]* slots of [0-9]* bytes" "$WORK/before-$served.log")
      echo "| $served | ${line%% slots*} | ${line##*of } |"
    done
    for store in noise512; do
      echo
      echo "# miss path, $store, before"
      "$BEFORE/voltree_bench_daemon" --store "$WORK/ct32.voltree" --miss-store "$WORK/$store.voltree" \
        --voltreed "$BEFORE/voltreed" --work "$WORK/before-$store" --workers "$WORKERS" --miss-only
    done
  fi
  echo
  echo "# after: $D"
  "$B" --store "$WORK/ct32.voltree" --miss-store "$WORK/noise512.voltree" --voltreed "$D" \
    --work "$WORK/after-alone" --workers "$WORKERS" --miss-only
  "$B" --store "$WORK/ct32.voltree" --miss-store "$WORK/noise512.voltree" --voltreed "$D" \
    --beside "$WORK/noisef32.voltree" --classes-mem $mem --work "$WORK/after-beside" \
    --workers "$WORKERS" --classes
  exit 0
fi

if [[ ${MISS_ONLY:-0} == 1 ]]; then
  echo "voltreed: $D"
  for store in noise512 ct32; do
    echo
    echo "# miss path, $store"
    "$B" --store "$WORK/ct32.voltree" --miss-store "$WORK/$store.voltree" --voltreed "$D" \
      --work "$WORK/run-$store" --workers "$WORKERS" --miss-only
  done
  exit 0
fi

echo
echo "# CT, 16^3 blocks (1000-block cut of 11,664-byte blocks)"
"$B" --store "$WORK/ct16.voltree" --miss-store "$WORK/noise512.voltree" --voltreed "$D" \
  --work "$WORK/run16" --seconds "$SECS" --clients "$CLIENTS" --workers "$WORKERS"
echo
echo "# CT, 32^3 blocks (all 293 nodes as the cut: 78,608-byte blocks)"
"$B" --store "$WORK/ct32.voltree" --miss-store "$WORK/ct32.voltree" --voltreed "$D" \
  --work "$WORK/run32" --cut 293 --seconds "$SECS" --clients "$CLIENTS" --workers "$WORKERS"
echo
# Streaming cuts (issue 16 item 1): a full-resolution cut larger than the daemon's cache.
# STREAM_N=1024 for docs/BENCHMARKS.md (a 2-minute import); 512 by default here.
WORK="$WORK/stream" N="${STREAM_N:-512}" bash "$root/bench/daemon/stream.sh" "$build"
