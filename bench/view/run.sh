#!/usr/bin/env bash
# voltree view benchmark (issue 15 item 8): a replayed orbit of STEPS steps (6° apart) in a
# STEPS window under Xvfb, on the sample CT and on a synthetic volume, then TF edits:
#   moving    each step's first frame (the camera just moved: a reduced draw scale, the
#             visibility savings on): frame ms (pipeline) and loop ms (frame + present + swap)
#   refine    a step's start to its final frame (full resolution, every block of the cut
#             drawn at its level): the time to full refinement when still
#   tf edit   a replay step that sets another TF: the TF sampled (tf ms), then its first
#             frame (errors recomputed through the tables, recut, drawn): tf ms + frame ms
# The blocks come from the local source (no daemon: background reconstruction) unless
# SOURCE=daemon (a voltreed started here).
#
# usage: bench/view/run.sh [BUILD_DIR]          (default: build)
#   WORK=/tmp/voltree-bench-view   scratch folder, deleted at the end
#   SIZE=512x512  STEPS=60  SYNTH_DIMS=512x512x512  CT_BUDGET=400  SYNTH_BUDGET=1000
#   SOURCE=local|daemon  DATASETS="ct synth"
set -euo pipefail

root=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$root/build}
V=$build/tools/voltree
D=$build/daemon/voltreed
WORK=${WORK:-/tmp/voltree-bench-view}
SIZE=${SIZE:-512x512}
STEPS=${STEPS:-60}
SYNTH_DIMS=${SYNTH_DIMS:-512x512x512}
SOURCE=${SOURCE:-local}
DATASETS=${DATASETS:-ct synth}
CT=$root/data/samples/cranium.raw
[[ -x $V ]] || { echo "run.sh: $V not built (ninja -C $build voltree)" >&2; exit 1; }
command -v xvfb-run >/dev/null || { echo "run.sh: xvfb-run missing (scripts/install-deps.sh)" >&2; exit 1; }
rm -rf "$WORK"
mkdir -p "$WORK"
daemon_pid=
cleanup() {
  [[ -n $daemon_pid ]] && kill "$daemon_pid" 2>/dev/null && wait "$daemon_pid" 2>/dev/null
  rm -rf "$WORK"
}
trap cleanup EXIT

stores=()
if [[ " $DATASETS " == *" ct "* ]]; then
  [[ -f $CT ]] || { echo "run.sh: $CT missing (scripts/fetch-samples.sh)" >&2; exit 1; }
  "$V" import "$CT" --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5 --block 16 -q \
    -o "$WORK/ct.voltree" >/dev/null 2>&1
  stores+=("ct|$WORK/ct.voltree|ct-bone|ct-skin-bone|${CT_BUDGET:-400}|CT 256x256x108 i16, 16^3 blocks")
fi
if [[ " $DATASETS " == *" synth "* ]]; then
  t0=$(date +%s)
  "$V" synth rm --dims "$SYNTH_DIMS" -o "$WORK/rm.raw" -q >/dev/null
  "$V" import "$WORK/rm.raw" --dims "$SYNTH_DIMS" --type u8 -q -o "$WORK/rm.voltree" >/dev/null 2>&1
  rm -f "$WORK/rm.raw"
  echo "synthetic rm $SYNTH_DIMS imported in $(( $(date +%s) - t0 )) s"
  stores+=("synth|$WORK/rm.voltree|mri|ct-bone|${SYNTH_BUDGET:-1000}|rm $SYNTH_DIMS u8, 32^3 blocks")
fi

socket_args=()
if [[ $SOURCE == daemon ]]; then
  paths=()
  for s in "${stores[@]}"; do IFS='|' read -r _ p _ <<<"$s"; paths+=("$p"); done
  "$D" --socket "$WORK/d.sock" --mem 1G --disk 0 "${paths[@]}" >"$WORK/daemon.log" 2>&1 &
  daemon_pid=$!
  for _ in $(seq 300); do [[ -S $WORK/d.sock ]] && break; sleep 0.1; done
  socket_args=(--socket "$WORK/d.sock")
else
  export VOLTREE_SOCKET=$WORK/none.sock  # no daemon: the local source
fi

for s in "${stores[@]}"; do
  IFS='|' read -r name store tf tf2 budget what <<<"$s"
  {
    for ((i = 0; i < STEPS; i++)); do echo "$(( i * 360 / STEPS )),15,1"; done
    # TF edits at a still view: there and back, twice.
    echo "0,15,1 tf=$tf2"; echo "0,15,1 tf=$tf"; echo "0,15,1 tf=$tf2"; echo "0,15,1 tf=$tf"
  } >"$WORK/$name.replay"
  xvfb-run -a -s "-screen 0 1280x1024x24" "$V" view "$store" --tf "$tf" --size "$SIZE" \
    --budget "$budget" "${socket_args[@]}" --replay "$WORK/$name.replay" \
    --screenshots "$WORK/$name-shots" --frames-json "$WORK/$name.jsonl" >"$WORK/$name.log" 2>&1 ||
    { cat "$WORK/$name.log" >&2; exit 1; }
  echo "$name|$what|$tf|$budget" >>"$WORK/datasets"
done

python3 - "$WORK" "$STEPS" "$SIZE" "$SOURCE" <<'PY'
import json, sys, os, statistics
work, steps, size, source = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
def pct(xs, p):
    xs = sorted(xs)
    if not xs: return float("nan")
    k = (len(xs) - 1) * p / 100
    lo = int(k); hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)
print(f"voltree view, {size} window under Xvfb, blocks from the {source} source; "
      f"load average {open('/proc/loadavg').read().split()[:3]}")
gl = [l for l in open(os.path.join(work, os.listdir(work)[0])) if False]
for line in open(os.path.join(work, "datasets")):
    name, what, tf, budget = line.strip().split("|")
    log = open(os.path.join(work, name + ".log")).read().splitlines()
    print(f"\n{name}: {what}, tf {tf}, budget {budget}; {log[0] if log else ''}")
    rows = [json.loads(l) for l in open(os.path.join(work, name + ".jsonl")) if l.strip()]
    orbit = [r for r in rows if r.get("step", 0) <= steps]
    tfs = [r for r in rows if r.get("step", 0) > steps]
    moving = [r for r in orbit if r["phase"] == "moving"]
    final = [r for r in orbit if r["phase"] == "final" and "step_ms" in r]
    print(f"{'':24} {'n':>4} {'p50':>8} {'p95':>8} {'max':>8}")
    def row(label, xs):
        print(f"{label:24} {len(xs):4d} {pct(xs,50):8.1f} {pct(xs,95):8.1f} {max(xs) if xs else float('nan'):8.1f}")
    row("moving frame ms", [r["frame_ms"] for r in moving])
    row("moving loop ms", [r["loop_ms"] for r in moving])
    row("moving draw ms", [r["draw_ms"] for r in moving])
    row("moving scale (%)", [100 * r["draw_width"] / r["width"] for r in moving])
    row("still frame ms (full)", [r["frame_ms"] for r in orbit if r["phase"] != "moving"])
    row("refine ms (step 1, cold)", [r["step_ms"] for r in final if r["step"] == 1])
    row("refine ms (steps 2..)", [r["step_ms"] for r in final if r["step"] > 1])
    row("frames per step", [sum(1 for r in orbit if r["step"] == s) for s in range(1, steps + 1)])
    first_tf = [r for r in tfs if "tf_ms" in r]
    row("tf ms (sample the TF)", [r["tf_ms"] for r in first_tf])
    row("tf errors ms (tables)", [r["errors_ms"] for r in first_tf])
    row("tf -> new frame ms", [r["tf_ms"] + r["frame_ms"] for r in first_tf])
    row("tf -> full refine ms", [r["step_ms"] for r in tfs if "step_ms" in r])
PY
