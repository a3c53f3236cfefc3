#!/usr/bin/env bash
# Two builds side by side on the same rm stores, interleaved (issue 21): the lazy errors' TF
# edit and camera step (voltree_bench_scale, with the eager side beside it up to EAGER_UP_TO),
# then one `voltree render` frame of the largest store, twice each. OLD_DIR holds the
# stores as the old build reads them, NEW_DIR the same data.mdb (hard links: `ln
# OLD_DIR/rmN.voltree/data.mdb NEW_DIR/rmN.voltree/`) with the new build's summary file
# (`voltree summarize`), for a change of the summary's version.
#
# usage: bench/scale/two_builds.sh OLD_BUILD NEW_BUILD OLD_DIR NEW_DIR
#   SIZES="1024 2048 4096"   rmN.voltree in both folders
#   METRICS="screen mse"  REPEAT=3  STEPS=8  EAGER_UP_TO=2048  RENDER=1 (0: no render frames)
set -euo pipefail
[[ $# -ge 4 ]] || { sed -n 2,12p "$0" >&2; exit 2; }
old_build=$1 new_build=$2 old_dir=$3 new_dir=$4
metrics=()
for m in ${METRICS:-screen mse}; do metrics+=(--metric "$m"); done
echo "load before: $(cat /proc/loadavg)"
last=
for n in ${SIZES:-1024 2048 4096}; do
  eager=false; ((n <= ${EAGER_UP_TO:-2048})) && eager=true
  for side in old new; do
    if [[ $side == old ]]; then b=$old_build d=$old_dir; else b=$new_build d=$new_dir; fi
    echo "== $side rm$n ($b)"
    "$b/bench/scale/voltree_bench_scale" --store "$d/rm$n.voltree" --tf mri --other ct-bone "${metrics[@]}" \
      --repeat "${REPEAT:-3}" --steps "${STEPS:-8}" --visibility false --eager "$eager" | grep -v "visib\|RSS at"
  done
  last=$n
done
if [[ ${RENDER:-1} == 1 ]]; then
  for side in old new; do
    if [[ $side == old ]]; then b=$old_build d=$old_dir; else b=$new_build d=$new_dir; fi
    for k in 1 2; do
      /usr/bin/time -f "render $side rm$last: %e s wall, %M KiB max RSS" "$b/tools/voltree" render "$d/rm$last.voltree" \
        --tf mri --budget 1000 --size 512x512 --json -o "${TMPDIR:-/tmp}/two_builds-$side.png" 2>&1 |
        grep -o '"errors_ms":[0-9.]*\|"total_ms":[0-9.]*\|render .*' | tr '\n' ' '
      echo
    done
  done
fi
echo "load after: $(cat /proc/loadavg)"
