#!/usr/bin/env bash
# voltree-mpi (issue 18): the import of a synthetic volume and the render of one view on
# 1, 2 and 4 MPI ranks, with the single-process commands beside them.
#
# Import: wall and CPU time (of every rank, from mpirun's children) and the CPU-time
# efficiency CPU(1 rank) / CPU(N ranks): on a machine with fewer cores than ranks the wall
# time cannot scale, the CPU time shows what the split costs. Every run uses the same
# tasks (--min-tasks), so the runs differ only in how many ranks share them.
# Render: per rank the ray casting (upload + draw) and IceT's compositing time, and the
# image bytes IceT sent; the frame is the slowest rank's ray casting plus the compositing.
#
# usage: bench/mpi/run.sh [BUILD_DIR]        (default: build)
#   N=1024         the synth:rm:N^3 volume (u8); N=512 for a quick run
#   RANKS="1 2 4"  MIN_TASKS=64  SIZE=1024x1024  BUDGET=4000  VIEW=30,15,1
#   WORK=/tmp/voltree-bench-mpi  scratch (removed at the end unless KEEP=1)
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$root/build}
V=$build/tools/voltree
M=$build/mpi/voltree-mpi
for b in "$V" "$M"; do
  [[ -x $b ]] || { echo "run.sh: $b not built (ninja -C $build voltree voltree-mpi)" >&2; exit 1; }
done
N=${N:-1024}
RANKS=${RANKS:-1 2 4}
MIN_TASKS=${MIN_TASKS:-64}
SIZE=${SIZE:-1024x1024}
BUDGET=${BUDGET:-4000}
VIEW=${VIEW:-30,15,1}
WORK=${WORK:-/tmp/voltree-bench-mpi}
mkdir -p "$WORK"
[[ ${KEEP:-0} == 1 ]] || trap 'rm -rf "$WORK"' EXIT
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 LP_NUM_THREADS=${LP_NUM_THREADS:-1}
mpi() { local np=$1; shift; mpirun --oversubscribe --bind-to none --mca btl self,vader --mca btl_vader_single_copy_mechanism none -x LP_NUM_THREADS -np "$np" "$M" "$@"; }
MPIRUN=(mpirun --oversubscribe --bind-to none --mca btl self,vader --mca btl_vader_single_copy_mechanism none -x LP_NUM_THREADS -np)
input="synth:rm:${N}x${N}x${N}"
echo "voltree-mpi on $(nproc) cores ($(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')); $input u8, 32³ blocks"
echo "load before: $(cat /proc/loadavg)"

# --- import
timed() {  # timed OUT CMD...: runs CMD, appends "wall cpu" to OUT
  local out=$1; shift
  /usr/bin/time -f "%e %U %S" -o "$WORK/time" "$@" >/dev/null
  awk '{printf "%s %.2f\n", $1, $2 + $3}' "$WORK/time" > "$out"
}
rm -rf "$WORK"/*.voltree*
timed "$WORK/t.serial" "$V" import "$input" --threads 1 --memory 3G -q -o "$WORK/serial.voltree"
printf "\n%-28s %9s %9s %12s %10s\n" "import" "wall s" "CPU s" "CPU eff." "identical"
read -r w c < "$WORK/t.serial"
printf "%-28s %9.1f %9.1f %12s %10s\n" "voltree import --threads 1" "$w" "$c" "-" "-"
cpu1=""
for np in $RANKS; do
  timed "$WORK/t.$np" "${MPIRUN[@]}" "$np" "$M" import "$input" --min-tasks "$MIN_TASKS" -o "$WORK/mpi$np.voltree"
  read -r w c < "$WORK/t.$np"
  [[ -n $cpu1 ]] || cpu1=$c
  same=no; cmp -s "$WORK/serial.voltree/data.mdb" "$WORK/mpi$np.voltree/data.mdb" && same=yes
  printf "%-28s %9.1f %9.1f %11.0f%% %10s\n" "voltree-mpi import -np $np" "$w" "$c" \
    "$(awk -v a="$cpu1" -v b="$c" 'BEGIN{print 100 * a / b}')" "$same"
  [[ $np == "${RANKS%% *}" ]] || rm -rf "$WORK/mpi$np.voltree"
done
echo "load after import: $(cat /proc/loadavg)"

# --- render: one view of the store
store=$WORK/serial.voltree
printf "\nrender %s, budget %s, view %s, LP_NUM_THREADS=%s per rank\n" "$SIZE" "$BUDGET" "$VIEW" "$LP_NUM_THREADS"
"$V" render "$store" --tf ct-bone --size "$SIZE" --budget "$BUDGET" --view "$VIEW" --json -o "$WORK/one.png" > "$WORK/one.json"
python3 - "$WORK/one.json" <<'PY'
import json, sys
j = json.load(open(sys.argv[1]))
print(f"{'voltree render':<24} blocks {j['blocks']:>5}  ray casting {j['render_ms']:8.1f} ms")
PY
printf "%-24s %-22s %10s %11s %9s %11s %8s %9s\n" "ranks" "ray casting ms/rank" "max" "composite" "frame" "composite %" "MB sent" "ΔE>=6 %"
for np in $RANKS; do
  mpi "$np" render "$store" --tf ct-bone --size "$SIZE" --budget "$BUDGET" --view "$VIEW" --json -o "$WORK/n.png" > "$WORK/n.json"
  de=$("$V" diff "$WORK/one.png" "$WORK/n.png" --json | python3 -c 'import json,sys; print(json.load(sys.stdin)["pct_ge_6"])')
  python3 - "$WORK/n.json" "$np" "$de" <<'PY'
import json, sys
j = json.load(open(sys.argv[1])); m = j["mpi"]
per = "/".join(f"{r['raycast_ms']:.0f}" for r in m["per_rank"])
comp = max(r["composite_ms"] for r in m["per_rank"])
frame = m["raycast_max_ms"] + comp
print(f"{'voltree-mpi -np ' + sys.argv[2]:<24} {per:<22} {m['raycast_max_ms']:10.1f} {comp:11.1f} {frame:9.1f} "
      f"{100 * comp / frame:10.1f}% {m['bytes_sent'] / 1e6:8.1f} {float(sys.argv[3]):9.3f}")
PY
done
echo "load after: $(cat /proc/loadavg)"
