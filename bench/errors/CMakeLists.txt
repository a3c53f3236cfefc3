# Error benchmarks: C++ helper for bench/errors/run.sh.
add_executable(voltree_bench_errors errors_bench.cc)
target_link_libraries(voltree_bench_errors PRIVATE voltree_storage CLI11::CLI11 nlohmann_json::nlohmann_json)
