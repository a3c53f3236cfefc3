# Per-frame work against the tree's size (issue 21): TF edit -> new cut, camera move -> new
# cut and the bytes a viewer holds, eager against lazy errors (bench/scale/run.sh).
add_executable(voltree_bench_scale scale_bench.cc)
target_link_libraries(voltree_bench_scale PRIVATE voltree_render voltree_storage CLI11::CLI11)
