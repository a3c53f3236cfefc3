# Renderer benchmarks: C++ driver for bench/render/run.sh.
add_executable(voltree_bench_render render_bench.cc)
target_link_libraries(voltree_bench_render PRIVATE voltree_render voltree_storage CLI11::CLI11
                      nlohmann_json::nlohmann_json)

# LOD benchmarks: prioritisation in blocks/s, visibility GPU vs CPU (docs/bench/lod.md).
add_executable(voltree_bench_lod lod_bench.cc)
target_link_libraries(voltree_bench_lod PRIVATE voltree_render voltree_storage CLI11::CLI11)
