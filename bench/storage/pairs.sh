#!/bin/bash
# Two builds side by side on the four volumes of docs/BENCHMARKS.md (issue 19): each import
# twice with one thread (user and sys CPU), the store on disk (du -sb, info's ratio), the
# whole-tree decode (voltree_bench_decode, thread CPU, best and median of 7). Prints the load.
#   bench/storage/pairs.sh OLD_BUILD NEW_BUILD [WORKDIR]
set -e
A=${1:?usage: pairs.sh OLD_BUILD NEW_BUILD [WORKDIR]}; B=${2:?usage: pairs.sh OLD_BUILD NEW_BUILD [WORKDIR]}
A=$(cd "$A" && pwd); B=$(cd "$B" && pwd)
S=$(cd "$(dirname "$0")/../.." && pwd)/data/samples
W=${3:-$(mktemp -d)}; mkdir -p "$W"; cd "$W"
echo "load before: $(cat /proc/loadavg)"
imp() { # build name args...
  local bin=$1 name=$2; shift 2
  /usr/bin/time -f "%U %S" -o $name.time $bin/tools/voltree import "$@" -q -f --threads 1 -o $name.voltree > /dev/null
}
for v in ct mri noise rm; do
  case $v in
    ct) args="$S/cranium.raw --dims 256x256x108 --type i16";;
    mri) args="$S/ch2.nii.gz";;
    noise) args="synth:noise:256x256x256";;
    rm) args="synth:rm:256x256x256";;
  esac
  imp $A $v-before $args
  imp $B $v-after $args
  imp $A $v-before2 $args
  imp $B $v-after2 $args
  for k in before after; do
    bin=$A; [ $k = after ] && bin=$B
    size=$(du -sb $v-$k.voltree | cut -f1)
    raw=$($bin/tools/voltree info --json $v-$k.voltree | python3 -c "import json,sys; j=json.load(sys.stdin); print('file_ratio=%.3f coef_ratio=%.3f' % (j['file_ratio'], j['coefficient_ratio']))")
    t1=$(cat $v-$k.time); t2=$(cat $v-${k}2.time)
    dec=$($bin/bench/storage/voltree_bench_decode $v-$k.voltree --repeat 7 --json | python3 -c "import json,sys; j=json.load(sys.stdin); print('MB/s/cpu best %.0f median %.0f' % (j['mb_per_s_cpu_best'], j['mb_per_s_cpu_median']))")
    echo "$v $k du=$size $raw import_cpu=[$t1] [$t2] decode=$dec"
  done
done
echo "load after: $(cat /proc/loadavg)"
