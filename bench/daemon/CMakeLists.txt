# voltreed benchmarks (bench/daemon/run.sh): latency, throughput, miss path, and the same
# blocks served by redis-server and memcached.
pkg_check_modules(HIREDIS IMPORTED_TARGET hiredis)
pkg_check_modules(LIBMEMCACHED IMPORTED_TARGET libmemcached)
if(HIREDIS_FOUND AND LIBMEMCACHED_FOUND)
  add_executable(voltree_bench_daemon daemon_bench.cc)
  target_link_libraries(voltree_bench_daemon PRIVATE voltree_client voltree_storage CLI11::CLI11
                        nlohmann_json::nlohmann_json PkgConfig::HIREDIS PkgConfig::LIBMEMCACHED)
else()
  message(STATUS "bench/daemon: hiredis or libmemcached missing; voltree_bench_daemon not built")
endif()
