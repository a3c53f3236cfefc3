#!/usr/bin/env bash
# Renderer benchmarks (issue 5), side by side in one run, printed as tables:
#   frames   frame time at 512^2 and 1024^2 for cuts of ~50, ~200 and ~1000 blocks
#            (mixed-level cuts refined breadth-first from the root), for several numbers of
#            blocks per draw call, and the single-texture full-resolution reference;
#   upload   time per block into the brick pool (glTextureSubImage3D, finished).
# Data: a synthetic Richtmyer-Meshkov-like volume (DIMS, u8, 32^3 blocks), imported here,
# with the "mri" transfer function (semi-transparent: long rays, little early termination).
#
# usage: bench/render/run.sh [BUILD_DIR]       (default: build)
#   WORK=/tmp/voltree-bench-render   scratch folder, deleted at the end
#   DIMS=384x384x384                 synthetic volume (1728 leaves)
#   SIZES=512,1024  CUTS=50,200,1000  BATCHES=0,1,16,64  FRAMES=3  TF=mri  SHADING=0
set -euo pipefail

root=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$root/build}
V=$build/tools/voltree
B=$build/bench/render/voltree_bench_render
WORK=${WORK:-/tmp/voltree-bench-render}
DIMS=${DIMS:-384x384x384}
for b in "$V" "$B"; do
  [[ -x $b ]] || { echo "run.sh: $b not built (ninja -C $build voltree voltree_bench_render)" >&2; exit 1; }
done
rm -rf "$WORK"
mkdir -p "$WORK"
trap 'rm -rf "$WORK"' EXIT

"$V" synth rm --dims "$DIMS" -o "$WORK/rm.raw" -q >/dev/null
"$V" import "$WORK/rm.raw" --dims "$DIMS" --type u8 -o "$WORK/rm.voltree" >/dev/null 2>&1
shade=()
[[ ${SHADING:-0} == 1 ]] && shade=(--shading)
"$B" --store "$WORK/rm.voltree" --tf "${TF:-mri}" --sizes "${SIZES:-512,1024}" \
  --cuts "${CUTS:-50,200,1000}" --batches "${BATCHES:-0,1,16,64}" --frames "${FRAMES:-3}" \
  "${shade[@]}" >"$WORK/results.jsonl"

python3 - "$WORK/results.jsonl" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
setup = next(r for r in rows if r["kind"] == "setup")
print(f"machine: {setup['gl_renderer']} via EGL {setup['egl_platform']}; "
      f"volume {setup['dims']} u8, blocks {setup['block']}, {setup['nodes']} nodes; "
      f"tf {setup['tf']}, view {setup['view']}, shading {setup['shading']}")
frames = [r for r in rows if r["kind"] == "frame"]
single = {r["size"]: r for r in rows if r["kind"] == "single"}
batches = sorted({r["batch"] for r in frames})
print()
print("frame time (ms, median); columns: blocks per draw call (0 = the whole cut in one call)")
head = f"{'image':>9} {'cut':>5} {'drawn':>5} {'levels (blocks per level)':>27} " + \
       " ".join(f"{('b=' + str(b)):>9}" for b in batches) + f" {'best fps':>9} {'vs single':>9}"
print(head)
print("-" * len(head))
for size in sorted({r["size"] for r in frames}):
    for blocks in sorted({r["blocks"] for r in frames}):
        rs = {r["batch"]: r for r in frames if r["size"] == size and r["blocks"] == blocks}
        if not rs: continue
        any_r = next(iter(rs.values()))
        levels = ",".join(str(n) for n in any_r["per_level"])
        best = min(r["ms"] for r in rs.values())
        ratio = best / single[size]["ms"] if size in single else float("nan")
        cells = " ".join(f"{rs[b]['ms']:9.1f}" if b in rs else f"{'-':>9}" for b in batches)
        print(f"{size:>4}x{size:<4} {blocks:>5} {any_r['drawn']:>5} {levels:>27} {cells} "
              f"{1000/best:9.2f} {ratio:9.2f}x")
for size, r in sorted(single.items()):
    print(f"{size:>4}x{size:<4} single-texture reference (full resolution): {r['ms']:.1f} ms ({r['fps']:.2f} fps)")
print()
print("upload into the brick pool (fresh pool, every block copied once, glFinish)")
print(f"{'blocks':>7} {'bytes/block':>12} {'total ms':>9} {'us/block':>9} {'MB/s':>8}")
for r in rows:
    if r["kind"] == "upload":
        print(f"{r['blocks']:>7} {r['block_bytes']:>12} {1e3*r['seconds']:9.2f} {r['us_per_block']:9.1f} {r['mb_per_s']:8.0f}")
PY
