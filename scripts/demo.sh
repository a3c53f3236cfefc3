#!/usr/bin/env bash
# make demo: the main job on the bundled sample data — import the CT head, serve it from
# voltreed, render it at full resolution and under small block budgets, and (once the LOD
# and compare commands exist) compare the metrics. Everything lands under out/demo/.
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${1:-build}
V=$BUILD/tools/voltree
D=$BUILD/daemon/voltreed
OUT=out/demo
mkdir -p "$OUT"

echo "== import the CT head (int16 256x256x108, 0.957x0.957x1.5 mm)"
$V import data/samples/cranium.raw --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5 \
  -o "$OUT/ct.voltree" --force
$V info "$OUT/ct.voltree"

SOCK="$OUT/voltreed.sock"
DAEMON_PID=""
if [[ -x $D ]]; then
  echo "== start voltreed"
  $D --socket "$SOCK" --mem 256M --disk 256M --spill-dir "$OUT/spill" "$OUT/ct.voltree" \
    >"$OUT/voltreed.log" 2>&1 &
  DAEMON_PID=$!
  trap '[[ -n $DAEMON_PID ]] && kill $DAEMON_PID 2>/dev/null; wait 2>/dev/null || true' EXIT
  for _ in $(seq 1 100); do [[ -S $SOCK ]] && break; sleep 0.05; done
  $V warm "$OUT/ct.voltree" --socket "$SOCK" --levels 0-2 || true
fi
SOCKOPT=()
[[ -n $DAEMON_PID ]] && SOCKOPT=(--socket "$SOCK")

echo "== render: full resolution and small budgets (bone; skin and bone)"
$V render "$OUT/ct.voltree" --tf ct-bone --budget 0 --view 200,10,1 --shading --size 512x512 "${SOCKOPT[@]}" -o "$OUT/bone_full.png"
$V render "$OUT/ct.voltree" --tf ct-bone --budget 50 --view 200,10,1 --shading --size 512x512 "${SOCKOPT[@]}" -o "$OUT/bone_50.png"
$V render "$OUT/ct.voltree" --tf ct-skin-bone --budget 0 --view 110,10,1 --shading --size 512x512 "${SOCKOPT[@]}" -o "$OUT/skin_full.png"
$V render "$OUT/ct.voltree" --tf ct-skin-bone --budget 50 --view 110,10,1 --shading --size 512x512 "${SOCKOPT[@]}" -o "$OUT/skin_50.png"
$V diff "$OUT/bone_full.png" "$OUT/bone_50.png" -o "$OUT/bone_50_diff.png"
$V diff "$OUT/skin_full.png" "$OUT/skin_50.png" -o "$OUT/skin_50_diff.png"

if [[ -n $DAEMON_PID ]]; then
  echo "== daemon counters"
  $V stat --socket "$SOCK" || true
fi

if $V help | grep -q '^  compare'; then
  echo "== compare the metrics (image, mse, snrmse, screen) on the CT"
  $V compare "$OUT/ct.voltree" --tf ct-bone --view 200,10,1 --budgets 20,50,120,200 \
    --size 256x256 "${SOCKOPT[@]}" -o "$OUT/compare"
fi

echo
echo "demo images are in $OUT/:"
ls -1 "$OUT"/*.png | sed 's/^/  /'
[[ -d $OUT/compare ]] && echo "  $OUT/compare/ (results.csv, pct_ge_6.png, blocks_per_level.png)"
exit 0
