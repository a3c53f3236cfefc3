#!/usr/bin/env bash
# Per-frame work against the tree's size (issue 21), eager and lazy errors side by side in
# one run (bench/scale/scale_bench.cc): TF edit -> new cut, camera move -> new cut, the
# visibility estimate (per box against ν on demand), and what a viewer's selection holds.
# Stores: the CT sample (32³ and 16³ blocks) and procedural rm volumes imported straight
# from the generator (`voltree import synth:rm:NxNxN`, no raw file).
#
# usage: bench/scale/run.sh [BUILD_DIR]       (default: build)
#   WORK=/tmp/voltree-bench-scale   scratch folder (stores are kept: KEEP=1)
#   SIZES=1024                      rm volumes; SIZES="1024 2048" for docs/BENCHMARKS.md (2048³: a
#                                   1.3 GB store, ~3 min CPU to import, 3 GB RSS to run)
#   REPEAT=3 STEPS=5 METRICS="screen image"
#   RM_DIR=DIR                      take rmN.voltree from DIR when there (e.g. imported earlier)
#   BEFORE=path/to/voltree          also an older build's `voltree render`: its max RSS and
#                                   time beside this build's, per rm store (the viewer's RSS)
#   BEFORE_BENCH=path/to/voltree_bench_scale   also an older build's benchmark, before this
#                                   build's, on the same stores (e.g. its visibility line)
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$root/build}
V=$build/tools/voltree
B=$build/bench/scale/voltree_bench_scale
WORK=${WORK:-/tmp/voltree-bench-scale}
for b in "$V" "$B"; do
  [[ -x $b ]] || { echo "run.sh: $b not built (ninja -C $build voltree voltree_bench_scale)" >&2; exit 1; }
done
mkdir -p "$WORK"
[[ ${KEEP:-0} == 1 ]] || trap 'rm -rf "$WORK"' EXIT
ct=$root/data/samples/cranium.raw
[[ -f $ct ]] || bash "$root/scripts/fetch-samples.sh"
for blk in 32 16; do
  [[ -d $WORK/ct$blk.voltree ]] || "$V" import "$ct" --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5 \
    --block $blk -q -o "$WORK/ct$blk.voltree" >/dev/null
done
metrics=()
for m in ${METRICS:-screen image}; do metrics+=(--metric "$m"); done
echo "load before: $(cat /proc/loadavg)"
for bench in ${BEFORE_BENCH:-} "$B"; do
  echo "== $bench"
  "$bench" --store "$WORK/ct32.voltree" --store "$WORK/ct16.voltree" --tf ct-bone --other ct-skin-bone \
    --repeat "${REPEAT:-3}" --steps "${STEPS:-5}" "${metrics[@]}"
done
rm_stores=()
for n in ${SIZES:-1024}; do
  s=$WORK/rm$n.voltree
  [[ -n ${RM_DIR:-} && -d $RM_DIR/rm$n.voltree ]] && s=$RM_DIR/rm$n.voltree
  [[ -d $s ]] || /usr/bin/time -f "import synth:rm:${n}^3: %e s wall, %U s user, %M KiB max RSS" \
    "$V" import "synth:rm:${n}x${n}x${n}" --memory 3G -q -o "$s" >/dev/null
  rm_stores+=(--store "$s")
done
for bench in ${BEFORE_BENCH:-} "$B"; do
  echo "== $bench"
  "$bench" "${rm_stores[@]}" --tf mri --other ct-bone --repeat "${REPEAT:-3}" --steps "${STEPS:-5}" "${metrics[@]}"
done
# A viewer process: one `voltree render` frame (the frame pipeline: errors, visibility, cut,
# draw) of budget 1000 at 512², its wall time and max RSS; the older build first.
for ((k = 1; k < ${#rm_stores[@]}; k += 2)); do
  s=${rm_stores[k]}
  for bin in ${BEFORE:-} "$V"; do
    /usr/bin/time -f "render $(basename "$s") ($bin): %e s wall, %M KiB max RSS" \
      "$bin" render "$s" --tf mri --budget 1000 --size 512x512 -o "$WORK/frame.png" >/dev/null
  done
done
echo "load after: $(cat /proc/loadavg)"
