#!/usr/bin/env bash
# The store on disk against general-purpose compressors, two builds side by side in one
# run (issue 19): for each volume, `du -b` of the store each build imports (default
# options), xz -9e, zstd -19 and zstd -3 -T1 of the raw voxels; whole-tree decode MB/s per
# core (voltree_bench_decode, best and median of REPEAT passes, each build on its own
# store, ROUNDS rounds interleaved); import CPU time (one thread) against zstd -3 -T1's CPU time. Prints a markdown
# table with the load average before and after.
#
# usage: bench/storage/compare_builds.sh OLD_BUILD NEW_BUILD
#   SYNTH=256x256x256   dims of the synthetic noise and rm volumes
#   REPEAT=5            counted passes of the decode bench
#   ROUNDS=3            decode rounds, old and new interleaved
#   WORK=/tmp/voltree-bench-compare   scratch folder, deleted at the end
set -euo pipefail

root=$(cd "$(dirname "$0")/../.." && pwd)
old=${1:?usage: compare_builds.sh OLD_BUILD NEW_BUILD}
new=${2:?usage: compare_builds.sh OLD_BUILD NEW_BUILD}
SYNTH=${SYNTH:-256x256x256}
REPEAT=${REPEAT:-5}
ROUNDS=${ROUNDS:-3}
WORK=${WORK:-/tmp/voltree-bench-compare}
for b in "$old" "$new"; do
  for t in tools/voltree bench/storage/voltree_bench_decode; do
    [[ -x $b/$t ]] || { echo "compare_builds.sh: $b/$t not built" >&2; exit 1; }
  done
done
for t in zstd xz /usr/bin/time python3; do
  command -v "$t" >/dev/null || { echo "compare_builds.sh: needs $t" >&2; exit 1; }
done
rm -rf "$WORK"
mkdir -p "$WORK"
trap 'rm -rf "$WORK"' EXIT
RES=$WORK/rows.jsonl
: >"$RES"
load_before=$(cut -d' ' -f1-3 /proc/loadavg)

# cpu CMD...: prints user+sys seconds of CMD (its output discarded).
cpu() {
  /usr/bin/time -f "%U %S" -o "$WORK/time.txt" "$@" >/dev/null 2>&1
  python3 -c "import sys; u, s = open(sys.argv[1]).read().split()[-2:]; print(round(float(u) + float(s), 3))" "$WORK/time.txt"
}
# decode BUILD STORE: "best median" MB/s of thread CPU time.
decode() {
  "$1/bench/storage/voltree_bench_decode" "$2" --repeat "$REPEAT" --json |
    python3 -c "import json, sys; d = json.load(sys.stdin); print(round(d['mb_per_s_cpu_best']), round(d['mb_per_s_cpu_median']))"
}

# one NAME INPUT RAW [import args...]: RAW is the headerless voxel file the compressors see.
one() {
  local name=$1 input=$2 raw=$3
  shift 3
  echo "== $name" >&2
  local raw_bytes xz zs19 z3 z3cpu
  raw_bytes=$(stat -c %s "$raw")
  xz -9e -T1 -k -c "$raw" >"$WORK/x.xz"
  xz=$(stat -c %s "$WORK/x.xz")
  zstd -19 -T1 -q -f "$raw" -o "$WORK/x.zst"
  zs19=$(stat -c %s "$WORK/x.zst")
  z3cpu=$(cpu zstd -3 -T1 -q -f "$raw" -o "$WORK/x.zst")
  z3=$(stat -c %s "$WORK/x.zst")
  rm -f "$WORK/x.xz" "$WORK/x.zst"
  local line="{\"name\": \"$name\", \"raw\": $raw_bytes, \"xz\": $xz, \"zstd19\": $zs19, \"zstd3\": $z3, \"z3cpu\": $z3cpu"
  for which in old new; do
    local b=${!which} store=$WORK/$name-$which.voltree
    local icpu disk
    icpu=$(cpu "$b/tools/voltree" import "$input" -o "$store" -q --threads 1 "$@")
    disk=$(du -sb "$store" | cut -f1)
    line+=", \"${which}_disk\": $disk, \"${which}_icpu\": $icpu"
  done
  # Decode: ROUNDS rounds, old and new interleaved (the machine's speed drifts); the best
  # pass of all, and the median of the rounds' medians.
  local old_dec="" new_dec=""
  for ((r = 0; r < ROUNDS; ++r)); do
    old_dec+="$(decode "$old" "$WORK/$name-old.voltree");"
    new_dec+="$(decode "$new" "$WORK/$name-new.voltree");"
  done
  line+=", \"old_dec\": \"$old_dec\", \"new_dec\": \"$new_dec\""
  rm -rf "$WORK/$name-old.voltree" "$WORK/$name-new.voltree"
  echo "$line}" >>"$RES"
}

samples=$root/data/samples
one ct "$samples/cranium.raw" "$samples/cranium.raw" --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5
python3 -c "
import gzip, struct, sys
d = gzip.open(sys.argv[1]).read()
open(sys.argv[2], 'wb').write(d[int(struct.unpack('<f', d[108:112])[0]):])" "$samples/ch2.nii.gz" "$WORK/ch2.raw"
one ch2 "$samples/ch2.nii.gz" "$WORK/ch2.raw"
rm -f "$WORK/ch2.raw"
for kind in noise rm; do
  "$new/tools/voltree" synth "$kind" --dims "$SYNTH" -o "$WORK/$kind.raw" -q >/dev/null
  one "$kind$SYNTH" "$WORK/$kind.nhdr" "$WORK/$kind.raw"
  rm -f "$WORK/$kind.raw" "$WORK/$kind.nhdr"
done

python3 - "$RES" "$old" "$new" "$load_before" "$(cut -d' ' -f1-3 /proc/loadavg)" "$(nproc)" <<'EOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
print(f"old = {sys.argv[2]}, new = {sys.argv[3]}; load average {sys.argv[4]} before, {sys.argv[5]} after; {sys.argv[6]} cores")
print()
print("| volume | raw MB | store old | store new | xz -9e | zstd -19 | zstd -3 | decode MB/s/core old (median) | new (median) | import CPU s old | new | zstd -3 -T1 CPU s | new / zstd -3 |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
for r in rows:
    raw = r["raw"]
    x = lambda b: f"{raw / b:.2f}x"
    def dec(runs):
        pairs = [tuple(map(int, p.split())) for p in runs.split(";") if p.strip()]
        meds = sorted(m for _, m in pairs)
        return max(b for b, _ in pairs), meds[len(meds) // 2]
    od, om = dec(r["old_dec"])
    nd, nm = dec(r["new_dec"])
    print(f"| {r['name']} | {raw / 1e6:.1f} | {x(r['old_disk'])} | **{x(r['new_disk'])}** | {x(r['xz'])} | {x(r['zstd19'])} | "
          f"{x(r['zstd3'])} | {od} ({om}) | {nd} ({nm}) | {r['old_icpu']:.2f} | {r['new_icpu']:.2f} | {r['z3cpu']:.2f} | "
          f"{r['new_icpu'] / max(r['z3cpu'], 1e-3):.1f}x |")
EOF
