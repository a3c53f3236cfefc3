#!/usr/bin/env bash
# voltree view on a time series (issue 20 item 4): the time to full refinement of a step
# the viewer prefetched (a neighbour of the step shown before: its error model loaded in the
# background, its cut's blocks built) against a step it did not (two steps away).
# A series of STEPS copies of one synthetic volume (same data, separate stores: nothing is
# shared between steps), replayed as time 0, 1, 3, 2, each held HOLD_MS after its refinement.
#
# usage: bench/view/series.sh [BUILD_DIR]        (default: build)
#   WORK=/tmp/voltree-bench-series  SIZE=256x256  DIMS=512x512x512  BUDGET=1000  HOLD_MS=3000
#   RUNS=2
set -euo pipefail

root=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$root/build}
V=$build/tools/voltree
WORK=${WORK:-/tmp/voltree-bench-series}
SIZE=${SIZE:-256x256}
DIMS=${DIMS:-512x512x512}
BUDGET=${BUDGET:-1000}
HOLD_MS=${HOLD_MS:-3000}
RUNS=${RUNS:-2}
[[ -x $V ]] || { echo "series.sh: $V not built (ninja -C $build voltree)" >&2; exit 1; }
command -v xvfb-run >/dev/null || { echo "series.sh: xvfb-run missing (scripts/install-deps.sh)" >&2; exit 1; }
rm -rf "$WORK"
mkdir -p "$WORK/steps"
trap 'rm -rf "$WORK"' EXIT

"$V" synth rm --dims "$DIMS" -o "$WORK/rm.raw" -q >/dev/null
IFS=x read -r dx dy dz <<<"$DIMS"
for t in 0 1 2 3; do
  printf 'NRRD0004\ntype: uchar\ndimension: 3\nsizes: %s %s %s\nendian: little\nencoding: raw\ndata file: %s\n' \
    "$dx" "$dy" "$dz" "$WORK/rm.raw" >"$WORK/steps/t$t.nhdr"
done
"$V" import "$WORK/steps" -q -o "$WORK/s.voltree" >/dev/null 2>&1
printf '30,15,1 %s time=0 hold=%s\n30,15,1 %s time=1 hold=%s\n30,15,1 %s time=3 hold=%s\n30,15,1 %s time=2\n' \
  "$BUDGET" "$HOLD_MS" "$BUDGET" "$HOLD_MS" "$BUDGET" "$HOLD_MS" "$BUDGET" >"$WORK/replay.txt"

echo "voltree view on a 4-step series of rm $DIMS u8, budget $BUDGET, $SIZE window, local source;" \
  "load average $(cut -d' ' -f1-3 /proc/loadavg)"
for run in $(seq 1 "$RUNS"); do
  rm -f "$WORK/frames.json"
  VOLTREE_SOCKET="$WORK/none.sock" xvfb-run -a "$V" view "$WORK/s.voltree" --tf mri --size "$SIZE" \
    --replay "$WORK/replay.txt" --screenshots "$WORK/shots" --frames-json "$WORK/frames.json" >/dev/null
  python3 - "$WORK/frames.json" "$run" <<'PY'
import json, sys
steps = {}
for line in open(sys.argv[1]):
    j = json.loads(line)
    s = steps.setdefault(j["step"], {"time": j["time"], "errors": 0.0, "frames": 0})
    s["errors"] += j["errors_ms"]
    s["frames"] += 1
    if "step_ms" in j:
        s["refine"] = j["step_ms"]
kind = {1: "first (cold)", 2: "prefetched", 3: "not prefetched", 4: "prefetched"}
if sys.argv[2] == "1":
    print(f"{'run':>3} {'step':>4} {'time':>4}  {'':16} {'refine ms':>9} {'errors ms':>9} {'frames':>6}")
for k in sorted(steps):
    s = steps[k]
    print(f"{sys.argv[2]:>3} {k:>4} {s['time']:>4}  {kind.get(k, ''):16} {s.get('refine', float('nan')):9.0f} "
          f"{s['errors']:9.0f} {s['frames']:6d}")
PY
done
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
