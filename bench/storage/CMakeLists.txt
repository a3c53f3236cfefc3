# Storage benchmarks: C++ helpers for bench/storage/run.sh.
add_executable(voltree_bench_decode decode_bench.cc)
target_link_libraries(voltree_bench_decode PRIVATE voltree_storage CLI11::CLI11 nlohmann_json::nlohmann_json)
add_executable(voltree_bench_coef_entropy coef_entropy.cc)
target_link_libraries(voltree_bench_coef_entropy PRIVATE voltree_storage CLI11::CLI11 nlohmann_json::nlohmann_json)
add_executable(voltree_bench_table_decode table_decode_bench.cc)
target_link_libraries(voltree_bench_table_decode PRIVATE voltree_storage CLI11::CLI11)
