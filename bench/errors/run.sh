#!/usr/bin/env bash
# Error benchmarks (issue 3), side by side in one run, printed as a table:
# transfer-function update time of the summary-table errors (storage/errors.h) against the
# voxel-by-voxel reference (storage/errors_reference.h), on
#   ct        the CT sample (256x256x108 i16, 32^3 blocks: 293 nodes)
#   noise     a synthetic fBm volume, 512x512x1280 u8, 32^3 blocks (11706 non-empty nodes)
#   big       optional (BIG=1024x1024x1024): the same at 1024^3, 37449 nodes; the reference
#             there only with BIG_REFERENCE=1 (it takes many minutes)
# Each update is a new transfer function (the base one shifted, as when dragging a window),
# image metric, one core; the reference runs once on the base TF, and both results are
# compared node by node.
#
# usage: bench/errors/run.sh [BUILD_DIR]        (default: build)
#   WORK=/tmp/voltree-bench-errors   scratch folder, deleted at the end
#   EDITS=30                         TF updates timed per data set
#   NOISE=512x512x1280               dims of the synthetic set (NOISE=0 skips it)
#   BIG=0                            e.g. 1024x1024x1024
set -euo pipefail

root=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$root/build}
V=$build/tools/voltree
B=$build/bench/errors/voltree_bench_errors
WORK=${WORK:-/tmp/voltree-bench-errors}
EDITS=${EDITS:-30}
NOISE=${NOISE:-512x512x1280}
BIG=${BIG:-0}
BIG_REFERENCE=${BIG_REFERENCE:-0}
for b in "$V" "$B"; do
  [[ -x $b ]] || { echo "run.sh: $b not built (ninja -C $build voltree voltree_bench_errors)" >&2; exit 1; }
done
command -v python3 >/dev/null || { echo "run.sh: needs python3" >&2; exit 1; }
rm -rf "$WORK"
mkdir -p "$WORK"
trap 'rm -rf "$WORK"' EXIT
RES=$WORK/results.jsonl

# bench_store NAME STORE TF [reference]
bench_store() {
  local name=$1 store=$2 tf=$3 ref=${4:-1}
  echo "== $name: errors for $tf" >&2
  local args=("$store" --tf "$tf" --edits "$EDITS")
  [[ $ref == 1 ]] && args+=(--reference)
  local j
  j=$("$B" "${args[@]}")
  python3 -c "import json,sys; d=json.loads(sys.argv[1]); d['name']=sys.argv[2]; print(json.dumps(d))" "$j" "$name" >>"$RES"
}

echo "== ct: import" >&2
"$V" import "$root/data/samples/cranium.raw" --dims 256x256x108 --type i16 \
  --spacing 0.957x0.957x1.5 -o "$WORK/ct.voltree" -q -f >/dev/null
bench_store ct-bone "$WORK/ct.voltree" ct-bone
bench_store ct-skin-bone "$WORK/ct.voltree" ct-skin-bone

synth_store() {  # NAME DIMS
  local name=$1 dims=$2
  echo "== $name: synth noise $dims + import" >&2
  "$V" synth noise --dims "$dims" -o "$WORK/$name.raw" -q >/dev/null
  "$V" import "$WORK/$name.raw" --dims "$dims" --type u8 -o "$WORK/$name.voltree" -q -f >/dev/null
  rm -f "$WORK/$name.raw" "$WORK/$name.nhdr"
}
if [[ $NOISE != 0 ]]; then
  synth_store noise "$NOISE"
  bench_store "noise $NOISE" "$WORK/noise.voltree" mri
fi
if [[ $BIG != 0 ]]; then
  synth_store big "$BIG"
  bench_store "noise $BIG" "$WORK/big.voltree" mri "$BIG_REFERENCE"
fi

python3 - "$RES" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
print("| data, TF | nodes (non-empty) | table cells | load s | update ms median (min, CPU) | reference s (reconstruct + per-voxel) | speed-up: total / per-voxel part | max rel. diff |")
print("|---|---|---|---|---|---|---|---|")
for r in rows:
    upd = r["update_seconds_median"]
    ref = r.get("reference")
    if ref:
        refs = f'{ref["seconds"]:.2f} ({ref["reconstruct_seconds"]:.2f} + {ref["voxel_seconds"]:.2f})'
        sp = f'{ref["seconds"]/upd:,.0f}x / {ref["voxel_seconds"]/upd:,.0f}x'
        diff = f'{ref["max_relative_difference"]:.1e}'
    else:
        refs, sp, diff = "-", "-", "-"
    print(f'| {r["name"]}, {r["tf"]} | {r["nodes"]} ({r["non_empty_nodes"]}) | {r["table_cells"]:,} | '
          f'{r["load_seconds"]:.2f} | {upd*1e3:.2f} ({r["update_seconds_min"]*1e3:.2f}, {r["update_cpu_seconds_median"]*1e3:.2f}) | '
          f'{refs} | {sp} | {diff} |')
print()
print("Paper (§IV-D, 256 levels, zigzag-coded tables): 5 s per update for VisWoman (9446 blocks), 13 s for RMI (10499 blocks).")
print("Targets: <= 50 ms for 10k blocks on one core; >= 100x faster than voxel by voxel.")
PY
