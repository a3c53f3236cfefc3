#!/usr/bin/env bash
# Reader benchmark (issue 20 item 6): the CT sample as a DICOM series (explicit VR little
# endian, JPEG-LS lossless), a multi-page TIFF and a folder of deflate TIFFs, against the
# same bytes raw: the reader alone (open + every plane, best of REPEAT, warm page cache),
# then the whole `voltree import` of each (best of REPEAT), side by side in one run.
#
# usage: bench/readers/run.sh [BUILD_DIR]   WORK=/tmp/voltree-bench-readers REPEAT=5
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$root/build}
V=$build/tools/voltree
B=$build/bench/readers/voltree_bench_readers
WORK=${WORK:-/tmp/voltree-bench-readers}
REPEAT=${REPEAT:-5}
CT=$root/data/samples/cranium.raw
for b in "$V" "$B"; do
  [[ -x $b ]] || { echo "run.sh: $b not built (ninja -C $build voltree voltree_bench_readers)" >&2; exit 1; }
done
[[ -f $CT ]] || { echo "run.sh: $CT missing (scripts/fetch-samples.sh)" >&2; exit 1; }
rm -rf "$WORK"; mkdir -p "$WORK"
trap 'rm -rf "$WORK"' EXIT

echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)   ($(nproc) cores, $(date -u +%FT%TZ))"
echo
echo "Reader alone (open_volume + read_planes of every plane):"
"$B" "$CT" "$WORK/in" --repeat "$REPEAT"
echo
echo "Whole command: voltree import INPUT -o STORE -q (best of $REPEAT, wall s):"
echo "| input | import s | vs raw |"
echo "|---|---|---|"
base=""
for spec in "raw|$WORK/in/ct.raw --dims 256x256x108 --type i16" "dicom, explicit VR LE|$WORK/in/dicom-raw" \
            "dicom, JPEG-LS|$WORK/in/dicom-jpegls" "tiff, multi-page|$WORK/in/ct.tif" "tiff, 108 deflate files|$WORK/in/tiff-deflate"; do
  name=${spec%%|*}; args=${spec#*|}
  best=""
  for _ in $(seq "$REPEAT"); do
    t0=$(date +%s.%N)
    # shellcheck disable=SC2086
    "$V" import $args -o "$WORK/s.voltree" -q -f >/dev/null 2>&1
    t=$(awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { print b - a }')
    best=$(awk -v t="$t" -v b="${best:-1e30}" 'BEGIN { print (t < b ? t : b) }')
  done
  [[ -n $base ]] || base=$best
  awk -v n="$name" -v t="$best" -v b="$base" 'BEGIN { printf "| %s | %.3f | %.2fx |\n", n, t, t / b }'
done
echo
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
