#!/usr/bin/env bash
# Two builds side by side on the same rm stores, interleaved (issue 21): the data-space
# errors' TF edit and camera step (voltree_bench_scale, lazy and eager), then one `voltree
# render` frame of the largest store, twice each. Used for the summary file's version 2 (the
# pair errors in the summary): OLD_DIR holds the stores with the old build's summary, NEW_DIR
# the same data.mdb (hard links: `ln DIR/rmN.voltree/data.mdb ...`) with the new one's.
#
# usage: bench/scale/summary_versions.sh OLD_BUILD NEW_BUILD OLD_DIR NEW_DIR [SIZES]
#   SIZES="1024 2048 4096" (rmN.voltree in both folders; the eager side is skipped at 4096)
set -euo pipefail
[[ $# -ge 4 ]] || { sed -n 2,9p "$0" >&2; exit 2; }
old_build=$1 new_build=$2 old_dir=$3 new_dir=$4
sizes=${5:-1024 2048 4096}
echo "load before: $(cat /proc/loadavg)"
last=
for n in $sizes; do
  eager=true; [[ $n == 4096 ]] && eager=false
  for side in old new; do
    if [[ $side == old ]]; then b=$old_build d=$old_dir; else b=$new_build d=$new_dir; fi
    echo "== $side rm$n ($b)"
    "$b/bench/scale/voltree_bench_scale" --store "$d/rm$n.voltree" --tf mri --other ct-bone --metric screen \
      --metric mse --repeat 3 --steps 8 --visibility false --eager "$eager" | grep -v "visib\|lazy state\|RSS at"
  done
  last=$n
done
for side in old new; do
  if [[ $side == old ]]; then b=$old_build d=$old_dir; else b=$new_build d=$new_dir; fi
  for k in 1 2; do
    /usr/bin/time -f "render $side rm$last: %e s wall, %M KiB max RSS" "$b/tools/voltree" render "$d/rm$last.voltree" \
      --tf mri --budget 1000 --size 512x512 --json -o "${TMPDIR:-/tmp}/summary_versions-$side.png" 2>&1 |
      grep -o '"errors_ms":[0-9.]*\|"total_ms":[0-9.]*\|render .*' | tr '\n' ' '
    echo
  done
done
echo "load after: $(cat /proc/loadavg)"
