#!/usr/bin/env bash
# Streaming cuts (issue 16 item 1), in one run: a full-resolution cut larger than voltreed's
# cache rendered through it (the cut acquired and drawn in front-to-back parts), against
# the local render of the same frame. Per row: wall time and peak RSS of the client (the
# `voltree render` process: time's maximum resident set) and of the daemon (VmHWM, which
# counts the pages of its segment it touched), the parts (leases) and brick-pool passes, and
# the image's ΔE against the local render of this build.
#
# usage: bench/daemon/stream.sh [BUILD_DIR] [BASE_BUILD_DIR]     (default: build)
#   BASE_BUILD_DIR: an older build whose two rows are run too (e.g. main's, before streaming)
#   N=1024   the procedural rm volume, N^3 u8, imported with `voltree import synth:rm:NxNxN`
#   STORE=path   use this store instead (not deleted)
#   MEM=256M   voltreed --mem     SIZE=512x512   TF=mri   VIEW=30,15,1
#   WORK=/tmp/voltree-bench-stream   scratch folder, deleted at the end
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$root/build}
base=${2:-}
N=${N:-1024}
MEM=${MEM:-256M}
SIZE=${SIZE:-512x512}
TF=${TF:-mri}
VIEW=${VIEW:-30,15,1}
WORK=${WORK:-/tmp/voltree-bench-stream}
for b in "$build/tools/voltree" "$build/daemon/voltreed"; do
  [[ -x $b ]] || { echo "stream.sh: $b not built (ninja -C $build voltree voltreed)" >&2; exit 1; }
done
if [[ -n $base ]]; then
  for b in "$base/tools/voltree" "$base/daemon/voltreed"; do
    [[ -x $b ]] || { echo "stream.sh: $b not built" >&2; exit 1; }
  done
fi
rm -rf "$WORK"
mkdir -p "$WORK/nodaemon"
daemon_pid=""
cleanup() {
  if [[ -n $daemon_pid ]]; then kill "$daemon_pid" 2>/dev/null || true; wait "$daemon_pid" 2>/dev/null || true; fi
  rm -rf "$WORK"
}
trap cleanup EXIT

V=$build/tools/voltree
store=${STORE:-}
if [[ -z $store ]]; then
  store=$WORK/rm$N.voltree
  /usr/bin/time -f "import synth:rm:${N}^3: %e s wall, %M KiB max RSS" \
    "$V" import "synth:rm:${N}x${N}x${N}" -q -o "$store" >/dev/null
fi

echo "# Streaming cuts: $store at --budget 0, ${SIZE}, tf $TF, view $VIEW"
echo
echo "machine: $(nproc) cores, $(awk '/MemTotal/ {printf "%.0f GiB", $2/1048576}' /proc/meminfo), $(uname -r); $(date -u +%Y-%m-%d)"
echo "load before: $(cat /proc/loadavg)"
echo

# row LABEL BUILD MODE(local|daemon) PNG: one `voltree render` (and for daemon a fresh voltreed).
rows=()
row() {
  local label=$1 b=$2 mode=$3 png=$4
  local v=$b/tools/voltree socket_args=() env_args=(env -u VOLTREE_SOCKET XDG_RUNTIME_DIR="$WORK/nodaemon")
  local daemon_rss="-"
  if [[ $mode == daemon ]]; then
    local sock=$WORK/d.sock
    rm -f "$sock"
    "$b/daemon/voltreed" --socket "$sock" --mem "$MEM" --disk 0 --log-level warn "$store" \
      >"$WORK/voltreed.log" 2>&1 &
    daemon_pid=$!
    for _ in $(seq 1 200); do
      "$v" stat --socket "$sock" >/dev/null 2>&1 && break
      sleep 0.1
    done
    socket_args=(--socket "$sock")
  fi
  local rc=0
  "${env_args[@]}" /usr/bin/time -f "%e %M" -o "$WORK/time.txt" "$v" render "$store" --tf "$TF" --view "$VIEW" \
    --budget 0 --size "$SIZE" --json "${socket_args[@]}" -o "$png" >"$WORK/out.json" 2>"$WORK/err.txt" || rc=$?
  if [[ $mode == daemon ]]; then
    daemon_rss=$(awk '/VmHWM/ {printf "%.0f", $2/1024}' "/proc/$daemon_pid/status")
    kill "$daemon_pid"
    wait "$daemon_pid" 2>/dev/null || true
    daemon_pid=""
  fi
  local wall rss
  read -r wall rss < <(tail -n 1 "$WORK/time.txt")
  if [[ $rc != 0 ]]; then
    rows+=("| $label | refused: $(tail -n 1 "$WORK/err.txt" | cut -c1-110) | $(awk "BEGIN {printf \"%.0f\", $rss/1024}") | $daemon_rss | - | - | - |")
    return
  fi
  local batches passes de="-"
  batches=$(python3 -c 'import json,sys; j=json.load(open(sys.argv[1])); print(j.get("batches","-"))' "$WORK/out.json")
  passes=$(python3 -c 'import json,sys; j=json.load(open(sys.argv[1])); print(j.get("pool_passes","-"))' "$WORK/out.json")
  if [[ -f $WORK/local.png && $png != "$WORK/local.png" ]]; then
    de=$("$V" diff "$WORK/local.png" "$png" --json |
      python3 -c 'import json,sys; j=json.load(sys.stdin); print("%.3f%% >= 6, max %.2f" % (j["pct_ge_6"], j["max"]))')
  fi
  rows+=("| $label | $wall | $(awk "BEGIN {printf \"%.0f\", $rss/1024}") | $daemon_rss | $batches | $passes | $de |")
}

row "local, this build" "$build" local "$WORK/local.png"
row "voltreed --mem $MEM, this build (streamed)" "$build" daemon "$WORK/daemon.png"
if [[ -n $base ]]; then
  row "local, $base" "$base" local "$WORK/base-local.png"
  row "voltreed --mem $MEM, $base" "$base" daemon "$WORK/base-daemon.png"
fi

echo "| render --budget 0 | wall s | client peak RSS MiB | daemon peak RSS MiB | leases | brick-pool passes | ΔE against the local render |"
echo "|---|---|---|---|---|---|---|"
printf '%s\n' "${rows[@]}"
echo
echo "load after: $(cat /proc/loadavg)"
