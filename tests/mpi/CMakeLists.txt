# voltree-mpi (mpi/): the k-d split alone, and the commands under mpirun on 1, 2 and 4 ranks
# against the single-process commands. `ctest -L mpi` runs these.
file(GLOB srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_test.cc ${CMAKE_CURRENT_SOURCE_DIR}/*_util.cc)
add_executable(mpi_tests ${srcs} ${CMAKE_SOURCE_DIR}/tests/render/render_test_util.cc)
target_include_directories(mpi_tests PRIVATE ${CMAKE_SOURCE_DIR}/tests/render)
target_link_libraries(mpi_tests PRIVATE voltree_mpi voltree_render GTest::gtest GTest::gtest_main)
target_compile_definitions(mpi_tests PRIVATE
  VOLTREE_BIN_DIR="${CMAKE_BINARY_DIR}"
  VOLTREE_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
  MPIEXEC="${MPIEXEC_EXECUTABLE}")
add_dependencies(mpi_tests voltree voltree-mpi)
set(env "")
if(VOLTREE_SANITIZE)
  # make test-asan: OpenMPI and llvmpipe keep allocations to exit (not ours); leaks unchecked.
  set(env ENVIRONMENT "ASAN_OPTIONS=detect_leaks=0:abort_on_error=0")
endif()
gtest_discover_tests(mpi_tests DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 1200 LABELS mpi ${env})
