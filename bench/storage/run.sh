#!/usr/bin/env bash
# Storage benchmarks (issue 2), side by side in one run, printed as tables:
#   A. lossless ratio on disk (raw bytes / the store's file bytes, what `du -b` counts), then
#      the split (coefficients, summary tables, node records, container: `voltree info --json`),
#      against zstd -19 and xz -9e of the same raw voxels; decode throughput per core
#      (voltree_bench_decode: every node from its parent, thread CPU time) and
#      `voltree export` (full resolution, checked bit-identical), with zstd -d beside it.
#   B. import time against `zstd -3` of the same raw file, one thread each and all threads.
#   C. peak RSS (/usr/bin/time -v) of importing a synthetic volume >= 8 GiB.
#   D. summary-table bytes as % of raw (the paper: 1.07%).
# Data sets: the CT (cranium.raw), the MRI (ch2.nii.gz), synthetic 512^3 rm and noise.
#
# usage: bench/storage/run.sh [BUILD_DIR]        (default: build)
#   BIG=2048x2048x2048   dims of the synthetic rm volume for C (BIG=0 skips C)
#   WORK=/tmp/voltree-bench-storage   scratch folder, deleted at the end
#   SYNTH_XZ=1           also xz -9e the 512^3 volumes (minutes each)
#   REPEAT=5             counted passes of the decode bench
#   SETS="ct ch2 rm512 noise512"   data sets for A, B, D (SETS="" with BIG=...: only C)
set -euo pipefail

root=$(cd "$(dirname "$0")/../.." && pwd)
build=${1:-$root/build}
V=$build/tools/voltree
DEC=$build/bench/storage/voltree_bench_decode
BIG=${BIG:-2048x2048x2048}
WORK=${WORK:-/tmp/voltree-bench-storage}
SYNTH_XZ=${SYNTH_XZ:-0}
REPEAT=${REPEAT:-5}
SETS=${SETS-ct ch2 rm512 noise512}
want() { [[ " $SETS " == *" $1 "* ]]; }
for b in "$V" "$DEC"; do
  [[ -x $b ]] || { echo "run.sh: $b not built (ninja -C $build voltree voltree_bench_decode)" >&2; exit 1; }
done
for t in zstd xz /usr/bin/time python3; do
  command -v "$t" >/dev/null || { echo "run.sh: needs $t" >&2; exit 1; }
done
rm -rf "$WORK"
mkdir -p "$WORK"
trap 'rm -rf "$WORK"' EXIT
RES=$WORK/results.jsonl

# timed OUT_PREFIX CMD... : runs CMD under /usr/bin/time; sets ${OUT_PREFIX}_wall, _cpu (user+sys), _rss (KiB).
timed() {
  local var=$1
  shift
  /usr/bin/time -f "%e %U %S %M" -o "$WORK/time.txt" "$@"
  read -r w u s m <"$WORK/time.txt"
  printf -v "${var}_wall" '%s' "$w"
  printf -v "${var}_cpu" '%s' "$(python3 -c "print(round($u + $s, 3))")"
  printf -v "${var}_rss" '%s' "$m"
}
jget() { python3 -c "import json,sys; print(json.loads(sys.argv[1])[sys.argv[2]])" "$1" "$2"; }
record() { echo "$1" >>"$RES"; }

# bench_set NAME INPUT RAW [import args...]: RAW is the headerless voxel file the
# compressors see (and that export must reproduce).
bench_set() {
  local name=$1 input=$2 raw=$3
  shift 3
  local store=$WORK/$name.voltree raw_bytes
  raw_bytes=$(stat -c %s "$raw")
  echo "== $name: $(basename "$input") ($raw_bytes bytes)" >&2

  timed imp "$V" import "$input" -o "$store" -f -q "$@"
  timed imp1 "$V" import "$input" -o "$store" -f -q --threads 1 "$@"
  local info
  info=$("$V" info --json "$store")
  timed z3 zstd -3 -T1 -q -f "$raw" -o "$WORK/$name.zst3"
  timed z3all zstd -3 -T0 -q -f "$raw" -o "$WORK/$name.zst3"
  timed z19 zstd -19 -T1 -q -f "$raw" -o "$WORK/$name.zst19"
  local z19_bytes xz_bytes=0 xz_cpu=0
  z19_bytes=$(stat -c %s "$WORK/$name.zst19")
  # zstd -d takes milliseconds on the small sets: repeat it to ~0.5 GB for a readable time.
  local reps=$(((500000000 + raw_bytes - 1) / raw_bytes))
  timed zd bash -c "for i in \$(seq $reps); do zstd -d -q -c '$WORK/$name.zst19' >/dev/null; done"
  zd_cpu=$(python3 -c "print($zd_cpu / $reps)")
  if [[ $name == ct || $name == ch2 || $SYNTH_XZ == 1 ]]; then
    timed xz xz -9e -T1 -k -c "$raw" >"$WORK/$name.xz"
    xz_bytes=$(stat -c %s "$WORK/$name.xz")
    rm -f "$WORK/$name.xz"
  fi
  rm -f "$WORK/$name.zst3" "$WORK/$name.zst19"

  local dec
  dec=$("$DEC" "$store" --repeat "$REPEAT" --json)
  timed exp "$V" export "$store" -o "$WORK/$name.export.raw" -q
  local identical=no
  cmp -s "$raw" "$WORK/$name.export.raw" && identical=yes
  rm -f "$WORK/$name.export.raw"

  record "$(python3 - "$name" "$raw_bytes" "$info" "$dec" <<EOF
import json, sys
name, raw, info, dec = sys.argv[1], int(sys.argv[2]), json.loads(sys.argv[3]), json.loads(sys.argv[4])
print(json.dumps(dict(name=name, raw=raw, dims="x".join(map(str, info["dims"])), type=info["type"],
  nodes=info["nodes"], empty=info["empty_nodes"], stored=info["stored_bytes"], apron=info["apron_bytes"],
  file=info["file_bytes"], records=info.get("record_bytes", 0), container=info["container_bytes"],
  tables=info["table_bytes"], zstd19=$z19_bytes, xz=$xz_bytes,
  imp_wall=$imp_wall, imp_cpu=$imp_cpu, imp1_wall=$imp1_wall, imp1_cpu=$imp1_cpu, imp_rss=$imp_rss,
  z3_wall=$z3_wall, z3_cpu=$z3_cpu, z3all_wall=$z3all_wall, z19_cpu=$z19_cpu, xz_cpu=$xz_cpu, zd_cpu=$zd_cpu,
  dec_cpu=dec["mb_per_s_cpu_best"], dec_cpu_med=dec["mb_per_s_cpu_median"], dec_leaf=dec["leaf_mb_per_s_cpu_best"], dec_entropy=dec["entropy_mb_per_s_cpu_best"],
  exp_wall=$exp_wall, exp_cpu=$exp_cpu, identical="$identical")))
EOF
)"
  rm -rf "$store"
}

samples=$root/data/samples
touch "$RES"
if want ct; then
  bench_set ct "$samples/cranium.raw" "$samples/cranium.raw" --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5
fi

# ch2: the compressors get the voxels themselves, from vox_offset of the decoded file.
if want ch2; then
  python3 -c "
import gzip, struct, sys
d = gzip.open(sys.argv[1]).read()
open(sys.argv[2], 'wb').write(d[int(struct.unpack('<f', d[108:112])[0]):])" "$samples/ch2.nii.gz" "$WORK/ch2.raw"
  bench_set ch2 "$samples/ch2.nii.gz" "$WORK/ch2.raw"
  rm -f "$WORK/ch2.raw"
fi

for kind in rm noise; do
  want "${kind}512" || continue
  "$V" synth "$kind" --dims 512x512x512 -o "$WORK/$kind.raw" -q >/dev/null
  bench_set "${kind}512" "$WORK/$kind.nhdr" "$WORK/$kind.raw"
  rm -f "$WORK/$kind.raw" "$WORK/$kind.nhdr"
done

# C. Peak RSS while importing a volume >= 8 GiB (streamed from disk, default --memory).
big_line=""
if [[ $BIG != 0 ]]; then
  big_bytes=$(python3 -c "import sys; x,y,z = map(int, sys.argv[1].split('x')); print(x*y*z)" "$BIG")
  avail=$(df -B1 --output=avail "$WORK" | tail -n 1)
  # raw + store (rm: well under the raw size) + slack
  if ((avail < big_bytes * 17 / 10)); then
    echo "run.sh: skipping C: $BIG needs ~$((big_bytes * 17 / 10 >> 30)) GiB in $WORK, $((avail >> 30)) GiB free" >&2
  else
    echo "== big: synth rm $BIG" >&2
    timed syn "$V" synth rm --dims "$BIG" -o "$WORK/big.raw" -q
    timed bz3 zstd -3 -T1 -q -f "$WORK/big.raw" -o "$WORK/big.zst3"
    rm -f "$WORK/big.zst3"
    /usr/bin/time -v "$V" import "$WORK/big.nhdr" -o "$WORK/big.voltree" -q 2>"$WORK/timev.txt" >/dev/null
    big_rss=$(awk -F': ' '/Maximum resident set size/ {print $2}' "$WORK/timev.txt")
    big_wall=$(awk -F': ' '/Elapsed \(wall clock\)/ {print $2}' "$WORK/timev.txt")
    big_user=$(awk -F': ' '/User time/ {print $2}' "$WORK/timev.txt")
    big_sys=$(awk -F': ' '/System time/ {print $2}' "$WORK/timev.txt")
    info=$("$V" info --json "$WORK/big.voltree")
    big_line=$(python3 - "$info" <<EOF
import json, sys
i = json.loads(sys.argv[1])
print(json.dumps(dict(dims="x".join(map(str, i["dims"])), raw=i["raw_bytes"], stored=i["stored_bytes"],
  tables=i["table_bytes"], nodes=i["nodes"], empty=i["empty_nodes"], rss_kib=$big_rss, wall="$big_wall",
  cpu=round($big_user + $big_sys, 1), synth_wall=$syn_wall, z3_wall=$bz3_wall, z3_cpu=$bz3_cpu)))
EOF
)
    rm -rf "$WORK/big.voltree" "$WORK/big.raw" "$WORK/big.nhdr"
  fi
fi

python3 - "$RES" "$big_line" <<'EOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
big = json.loads(sys.argv[2]) if sys.argv[2] else None
mb = lambda b: b / 1e6
print("\nA. Lossless ratio on disk (raw / the store's files, voltree info: du -b less the lock file), its split, and decode, one core")
print(f"{'set':8} {'dims':14} {'type':4} {'on disk':>8} {'coefs':>7} {'tables':>7} {'records':>7} {'contain.':>8} "
      f"{'zstd-19':>8} {'xz -9e':>8} {'empty':>9} "
      f"{'decode MB/s':>11} {'(median)':>8} {'leaves':>7} {'entropy':>7} {'export MB/s':>11} {'zstd -d':>8} {'exact':>5}")
for r in rows:
    xz = f"{r['raw'] / r['xz']:.2f}x" if r['xz'] else "-"
    print(f"{r['name']:8} {r['dims']:14} {r['type']:4} {r['raw'] / r['file']:7.2f}x {r['raw'] / r['stored']:6.2f}x "
          f"{100 * r['tables'] / r['raw']:6.2f}% {100 * r['records'] / r['raw']:6.2f}% {100 * r['container'] / r['file']:7.2f}% "
          f"{r['raw'] / r['zstd19']:7.2f}x "
          f"{xz:>8} {r['empty']:>4}/{r['nodes']:<4} {r['dec_cpu']:11.0f} {r['dec_cpu_med']:8.0f} {r['dec_leaf']:7.0f} {r['dec_entropy']:7.0f} "
          f"{mb(r['raw']) / r['exp_wall']:11.0f} {mb(r['raw']) / r['zd_cpu'] if r['zd_cpu'] else 0:8.0f} {r['identical']:>5}")
print("\nB. Import time against zstd -3 of the same raw file (seconds; wall, with CPU in brackets)")
print(f"{'set':8} {'import 1 thr':>16} {'zstd -3 -T1':>16} {'ratio':>7} {'import all':>16} {'zstd -3 -T0':>12} {'ratio':>7}")
for r in rows:
    print(f"{r['name']:8} {r['imp1_wall']:7.2f} ({r['imp1_cpu']:6.2f}) {r['z3_wall']:7.2f} ({r['z3_cpu']:6.2f}) "
          f"{r['imp1_wall'] / max(r['z3_wall'], 1e-3):6.1f}x {r['imp_wall']:7.2f} ({r['imp_cpu']:6.2f}) "
          f"{r['z3all_wall']:12.2f} {r['imp_wall'] / max(r['z3all_wall'], 1e-3):6.1f}x")
print("\nC. Peak RSS importing a synthetic volume >= 8 GiB (default --memory)")
if big:
    print(f"rm {big['dims']} u8: {big['raw'] / 2**30:.1f} GiB raw, peak RSS {big['rss_kib'] / 2**20:.2f} GiB, "
          f"import {big['wall']} wall ({big['cpu']} s CPU), zstd -3 -T1 {big['z3_wall']:.0f} s "
          f"({big['z3_cpu']:.0f} s CPU), "
          f"synth {big['synth_wall']:.0f} s; ratio {big['raw'] / big['stored']:.2f}x, "
          f"{big['empty']}/{big['nodes']} empty nodes, tables {100 * big['tables'] / big['raw']:.2f}% of raw")
else:
    print("skipped")
print("\nD. Summary tables as % of raw (paper: 1.07%)")
for r in rows:
    print(f"{r['name']:8} {100 * r['tables'] / r['raw']:6.2f}%   (apron {100 * r['apron'] / r['raw']:.2f}% of raw, "
          f"{100 * r['apron'] / r['stored']:.1f}% of stored)")
if big:
    print(f"{'big':8} {100 * big['tables'] / big['raw']:6.2f}%")
EOF
