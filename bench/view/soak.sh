#!/usr/bin/env bash
# A long session on one daemon: VIEWERS `voltree view` windows (Xvfb) at once on a small
# RAM tier (evictions and disk-tier spills all the time), each replaying STEPS steps of an
# orbit with a TF switch every 10 steps and a budget cycling through 50, 200, 400 and 0
# (every block), while a sampler records every process's resident memory, open file
# descriptors and threads every SAMPLE seconds. What a workstation left running for a
# day would show: memory or descriptors that grow with the steps are a leak.
#
# usage: bench/view/soak.sh [BUILD_DIR]      (default: build)
#   WORK=/tmp/voltree-bench-soak   scratch folder, deleted at the end
#   STEPS=600  VIEWERS=2  SIZE=256x256  SAMPLE=5  MEM=48M  DISK=96M
# Prints a table of samples, then per process: RSS a quarter of the way in (warm),
# at the end, and the growth per 1000 steps; fds and threads at the start and the end.
set -euo pipefail

root=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$root/build}
V=$build/tools/voltree
D=$build/daemon/voltreed
WORK=${WORK:-/tmp/voltree-bench-soak}
STEPS=${STEPS:-600}
VIEWERS=${VIEWERS:-2}
SIZE=${SIZE:-256x256}
SAMPLE=${SAMPLE:-5}
MEM=${MEM:-48M}
DISK=${DISK:-96M}
CT=$root/data/samples/cranium.raw
[[ -x $V && -x $D ]] || { echo "soak.sh: build $V and $D first" >&2; exit 1; }
command -v xvfb-run >/dev/null || { echo "soak.sh: xvfb-run missing (scripts/install-deps.sh)" >&2; exit 1; }
[[ -f $CT ]] || { echo "soak.sh: $CT missing (scripts/fetch-samples.sh)" >&2; exit 1; }
rm -rf "$WORK"
mkdir -p "$WORK"
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$WORK"
}
trap cleanup EXIT

"$V" import "$CT" --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5 --block 16 -q \
  -o "$WORK/ct.voltree" >/dev/null 2>&1
"$D" --socket "$WORK/d.sock" --mem "$MEM" --disk "$DISK" --spill-dir "$WORK/spill" "$WORK/ct.voltree" \
  >"$WORK/daemon.log" 2>&1 &
daemon=$!
pids+=("$daemon")
for _ in $(seq 300); do [[ -S $WORK/d.sock ]] && break; sleep 0.1; done
[[ -S $WORK/d.sock ]] || { cat "$WORK/daemon.log" >&2; exit 1; }

budgets=(50 200 400 0)
tfs=(ct-bone ct-skin-bone ct-skin)
viewer_pids=()
for ((k = 0; k < VIEWERS; k++)); do
  for ((i = 0; i < STEPS; i++)); do
    line="$(( (i * 7 + k * 90) % 360 )),$(( 10 + (i % 5) * 5 )),1 ${budgets[$(( (i / 5) % 4 ))]}"
    (( i % 10 == 9 )) && line+=" tf=${tfs[$(( (i / 10 + k) % 3 ))]}"
    echo "$line"
  done >"$WORK/v$k.replay"
  mkdir -p "$WORK/shots$k"
  xvfb-run -a -s "-screen 0 640x480x24" "$V" view "$WORK/ct.voltree" --tf ct-bone --size "$SIZE" \
    --socket "$WORK/d.sock" --replay "$WORK/v$k.replay" --screenshots "$WORK/shots$k" \
    --frames-json "$WORK/v$k.jsonl" >"$WORK/v$k.log" 2>&1 &
  viewer_pids+=($!)
  pids+=($!)
done

# The viewer processes themselves (xvfb-run runs them as its children).
vexe=$(readlink -f "$V")
declare -A vp
for _ in $(seq 200); do
  all=1
  for ((k = 0; k < VIEWERS; k++)); do
    if [[ -z ${vp[$k]:-} ]]; then
      for c in $(pgrep -f "v$k.replay" || true); do
        [[ $(readlink -f "/proc/$c/exe" 2>/dev/null) == "$vexe" ]] && vp[$k]=$c
      done
    fi
    [[ -n ${vp[$k]:-} ]] || all=0
  done
  (( all )) && break
  sleep 0.1
done

field() { awk -v k="$2:" '$1 == k { print $2 }' "/proc/$1/status" 2>/dev/null || echo 0; }
sample() {  # t, then per process: rss KiB, fds, threads, steps done
  local out="$1"
  for p in "$daemon" $(for ((k = 0; k < VIEWERS; k++)); do echo "${vp[$k]:-0}"; done); do
    if [[ -d /proc/$p ]]; then
      out+=" $(field "$p" VmRSS) $(ls "/proc/$p/fd" 2>/dev/null | wc -l) $(field "$p" Threads)"
    else
      out+=" - - -"
    fi
  done
  for ((k = 0; k < VIEWERS; k++)); do
    # Steps begun: the last frame's step number (0 before the first frame).
    local at
    at=$(grep -o '"step":[0-9]*' "$WORK/v$k.jsonl" 2>/dev/null | tail -1 | cut -d: -f2 || true)
    out+=" ${at:-0}"
    # Keep the disk use flat: the screenshots are not what is measured.
    find "$WORK/shots$k" -name '*.png' -delete 2>/dev/null || true
  done
  echo "$out $(cut -d' ' -f1 /proc/loadavg)" >>"$WORK/samples"
}
t0=$(date +%s)
: >"$WORK/samples"
while :; do
  running=0
  for p in "${viewer_pids[@]}"; do kill -0 "$p" 2>/dev/null && running=1; done
  (( running )) || break
  sample $(( $(date +%s) - t0 ))
  sleep "$SAMPLE"
done
for ((k = 0; k < VIEWERS; k++)); do
  wait "${viewer_pids[$k]}" || { echo "soak.sh: viewer $k failed:" >&2; tail -5 "$WORK/v$k.log" >&2; exit 1; }
done
sample $(( $(date +%s) - t0 ))

python3 - "$WORK" "$VIEWERS" "$STEPS" "$SIZE" "$MEM" "$DISK" <<'PY'
import sys, json, os
work, viewers, steps, size, mem, disk = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5], sys.argv[6]
names = ["voltreed"] + [f"viewer {k}" for k in range(viewers)]
rows = []
for line in open(os.path.join(work, "samples")):
    f = line.split()
    t = float(f[0]); procs = []
    for i in range(len(names)):
        a = f[1 + 3 * i: 4 + 3 * i]
        procs.append(None if a[0] == "-" else (int(a[0]), int(a[1]), int(a[2])))
    at = [int(x) if x.isdigit() else 0 for x in f[1 + 3 * len(names): 1 + 3 * len(names) + viewers]]
    rows.append((t, procs, at, f[-1]))
steps_at = [r[2] for r in rows]
frames = {}
for k in range(viewers):
    frames[k] = [json.loads(l) for l in open(os.path.join(work, f"v{k}.jsonl")) if l.strip()]
print(f"soak: {viewers} viewers x {steps} steps ({size}, CT 16^3 blocks, budgets 50/200/400/all, a TF switch every 10 steps)"
      f" on one voltreed (--mem {mem} --disk {disk}); load average at the end {rows[-1][3]}")
hdr = f"{'s':>6} " + " ".join(f"{n + ' RSS MiB':>17} {'fds':>4} {'thr':>4}" for n in names) + "  steps"
print(hdr)
every = max(1, len(rows) // 20)
for i, (t, procs, shots, load) in enumerate(rows):
    if i % every and i != len(rows) - 1: continue
    cells = []
    for p in procs:
        cells.append(f"{'-':>17} {'-':>4} {'-':>4}" if p is None else f"{p[0] / 1024:17.1f} {p[1]:4d} {p[2]:4d}")
    print(f"{t:6.0f} " + " ".join(cells) + "  " + "/".join(str(s) for s in steps_at[i]))
print()
print(f"{'process':10} {'RSS warm MiB':>13} {'RSS end MiB':>12} {'growth MiB / 1000 steps':>24} {'fds start/end':>14} {'threads start/end':>18}")
for i, n in enumerate(names):
    # The daemon's steps are every viewer's; a viewer's its own.
    steps_of = (lambda a: sum(a)) if i == 0 else (lambda a, k=i - 1: a[k])
    pts = [(steps_of(steps_at[j]), rows[j][1][i]) for j in range(len(rows)) if rows[j][1][i] is not None]
    if len(pts) < 2: continue
    total = steps_of(steps_at[-1]) or 1
    # Warm: a quarter of the way in (every budget and TF of the cycle seen many times).
    warm_steps, warm = next(((s, p) for s, p in pts if s >= total / 4), pts[0])
    end_steps, end = pts[-1]
    per = (end[0] - warm[0]) / 1024 / max(1, end_steps - warm_steps) * 1000
    print(f"{n:10} {warm[0] / 1024:13.1f} {end[0] / 1024:12.1f} {per:24.2f} {pts[0][1][1]:>6}/{end[1]:<7} {pts[0][1][2]:>8}/{end[2]:<9}")
for k in range(viewers):
    fr = frames[k]
    print(f"viewer {k}: {len(fr)} frames, {sum(1 for r in fr if r.get('phase') == 'final')} final")
PY
