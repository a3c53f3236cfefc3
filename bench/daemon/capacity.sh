#!/usr/bin/env bash
# voltreed's capacity contract (issue 16 item 2): 4 clients whose cuts together are 3x the
# cache, all started at once. Each client is `voltree warm --cuts` of the same build as the
# daemon (acquire in batches of the size its build chooses, wait, release). Prints, per
# build: each client's time to finish (or how it failed), then the daemon's counters
# sampled over time (pinned blocks, queued and running rebuilds, waiting requests), and
# the load average. Writes a gnuplot PNG of the samples when gnuplot is installed.
#
# usage: bench/daemon/capacity.sh [BUILD_DIR [BEFORE_BIN_DIR]]
#   BUILD_DIR        this build (default: build): tools/voltree, daemon/voltreed
#   BEFORE_BIN_DIR   a folder holding voltree and voltreed of another build (e.g. main),
#                    run the same way first
#   WORK=/tmp/voltree-bench-capacity   SLOTS=100   CUT=75   CLIENTS=4   TIMEOUT=30
#   PNG=docs/bench/capacity.png  (written when gnuplot is there)
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$root/build}
before=${2:-}
WORK=${WORK:-/tmp/voltree-bench-capacity}
SLOTS=${SLOTS:-100}
CUT=${CUT:-75}
CLIENTS=${CLIENTS:-4}
TIMEOUT=${TIMEOUT:-30}
PNG=${PNG-$root/docs/bench/capacity.png}
ct=$root/data/samples/cranium.raw
[[ -f $ct ]] || { echo "capacity.sh: $ct missing (scripts/fetch-samples.sh)" >&2; exit 1; }
for b in "$build/tools/voltree" "$build/daemon/voltreed"; do
  [[ -x $b ]] || { echo "capacity.sh: $b not built" >&2; exit 1; }
done
rm -rf "$WORK"
mkdir -p "$WORK"
daemon_pid=
cleanup() {
  [[ -n $daemon_pid ]] && kill "$daemon_pid" 2>/dev/null || true
  rm -rf "$WORK"
}
trap cleanup EXIT

V=$build/tools/voltree
"$V" import "$ct" --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5 --block 32 -q \
  -o "$WORK/ct32.voltree" >/dev/null
# The level-3 blocks (8x8x4 = 256) in Morton order (spatially coherent, as a renderer's
# batches are); client k takes CUT of them from k*step, so the cuts overlap a little and
# together hold CLIENTS*CUT blocks.
step=$(( (256 - CUT) / (CLIENTS > 1 ? CLIENTS - 1 : 1) ))
all=()
for ((m = 0; m < 256; ++m)); do
  x=$(( (m & 1) | ((m >> 2) & 2) | ((m >> 4) & 4) ))
  y=$(( ((m >> 1) & 1) | ((m >> 3) & 2) | ((m >> 5) & 4) ))
  z=$(( ((m >> 2) & 1) | ((m >> 4) & 2) ))
  all+=("L3($x,$y,$z)")
done
for ((k = 0; k < CLIENTS; ++k)); do
  printf '%s\n' "${all[@]:$((k * step)):$CUT}" | paste -sd' ' > "$WORK/cut$k.txt"
done
# --mem for exactly SLOTS slots of 78,608-byte blocks (stride 78,656 + a 32-byte SlotInfo;
# a build with 24- or 16-byte SlotInfos gets the same count).
mem=$(( 2 * 4096 + SLOTS * (78656 + 32) + 100 ))

echo "# voltreed capacity: $CLIENTS clients, cuts of $CUT blocks ($(( CLIENTS * CUT )) in all) on a $SLOTS-slot cache"
echo
echo "machine: $(nproc) cores, $(awk '/MemTotal/ {printf "%.0f GiB", $2/1048576}' /proc/meminfo), $(uname -r); $(date -u +%Y-%m-%d)"
echo "store: the CT, 32^3 blocks (78,608 B); voltreed --mem $mem --disk 0 --workers 2 --no-prefetch"
echo "clients: voltree warm STORE --cuts cutK.txt --timeout $TIMEOUT (each its build's batch size)"

since() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.3f", a - b }'; }

# run LABEL VOLTREE VOLTREED
run() {
  local label=$1 v=$2 d=$3 dir=$WORK/$1
  mkdir -p "$dir"
  local sock=$dir/d.sock
  "$d" --socket "$sock" --mem "$mem" --disk 0 --workers 2 --no-prefetch \
    --spill-dir "$dir/spill" "$WORK/ct32.voltree" > "$dir/daemon.log" 2>&1 &
  daemon_pid=$!
  for _ in $(seq 200); do "$v" stat --socket "$sock" >/dev/null 2>&1 && break; sleep 0.05; done
  local t0 pids=()
  t0=$(date +%s.%N)
  for ((k = 0; k < CLIENTS; ++k)); do
    ( s=$(date +%s.%N)
      if "$v" warm "$WORK/ct32.voltree" --cuts "$WORK/cut$k.txt" --socket "$sock" \
           --timeout "$TIMEOUT" -q > "$dir/client$k.out" 2> "$dir/client$k.err"; then rc=0; else rc=$?; fi
      e=$(date +%s.%N)
      echo "$rc $(since "$s" "$t0") $(since "$e" "$t0")" > "$dir/client$k.time" ) &
    pids+=($!)
  done
  # Sample the counters until every client is done.
  : > "$dir/samples"
  while :; do
    local alive=0
    for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && alive=1; done
    local now
    now=$(since "$(date +%s.%N)" "$t0")
    "$v" stat --socket "$sock" --json 2>/dev/null |
      awk -v t="$now" '{
        n = split($0, kv, ",");
        for (i = 1; i <= n; ++i) { gsub(/[{}" ]/, "", kv[i]); split(kv[i], p, ":"); val[p[1]] = p[2] }
        w = ("waiting_requests" in val) ? val["waiting_requests"] : "-";
        printf "%.2f %s %s %s %s\n", t, val["pinned_blocks"], val["queued_jobs"], val["running_jobs"], w }' \
      >> "$dir/samples" || true
    [[ $alive == 0 ]] && break
    sleep 0.25
  done
  wait "${pids[@]}" 2>/dev/null || true
  kill "$daemon_pid" 2>/dev/null || true
  wait "$daemon_pid" 2>/dev/null || true
  daemon_pid=

  echo
  echo "## $label"
  echo
  echo "| client | blocks | finished after | result |"
  echo "|---|---|---|---|"
  for ((k = 0; k < CLIENTS; ++k)); do
    read -r rc s e < "$dir/client$k.time"
    if [[ $rc == 0 ]]; then res=ok; else res="exit $rc: $(tr -d '\n' < "$dir/client$k.err" | cut -c1-110)"; fi
    printf '| %d | %d | %.2f s | %s |\n' "$k" "$CUT" "$e" "$res"
  done
  echo
  echo "counters over time (every 0.25 s; a row per second and the last):"
  echo
  echo "| t (s) | pinned_blocks | queued_jobs | running_jobs | waiting_requests |"
  echo "|---|---|---|---|---|"
  awk 'BEGIN { next_t = 0 } { last = $0; if ($1 >= next_t) { printf "| %s | %s | %s | %s | %s |\n", $1, $2, $3, $4, $5; next_t = int($1) + 1 } }
       END { printf "| %s | %s | %s | %s | %s |\n", $1, $2, $3, $4, $5 }' "$dir/samples" |
    awk '!seen[$0]++'
  cp "$dir/samples" "$WORK/samples-$label"
}

if [[ -n $before ]]; then
  run before "$before/voltree" "$before/voltreed"
fi
run after "$build/tools/voltree" "$build/daemon/voltreed"

echo
echo "load average: $(cat /proc/loadavg)"

if command -v gnuplot >/dev/null && [[ -n $PNG ]]; then
  plots="'$WORK/samples-after' using 1:2 with lines title 'pinned (after)', '$WORK/samples-after' using 1:(\$5) with steps title 'waiting requests (after)'"
  if [[ -n $before ]]; then
    plots="'$WORK/samples-before' using 1:2 with lines title 'pinned (before)', $plots"
  fi
  gnuplot <<EOF
set terminal png size 800,400
set output '$PNG'
set xlabel 'seconds'
set ylabel 'blocks / requests'
set title '$CLIENTS clients, cuts of $CUT blocks, $SLOTS-slot cache'
set key below
set yrange [0:$(( SLOTS * 11 / 10 ))]
plot $plots
EOF
  echo "plot: $PNG"
fi
