# One GoogleTest binary per module folder (tests/<module>/*_test.cc), run by ctest.
# Tests find the sample data through VOLTREE_SAMPLES (scripts/fetch-samples.sh) and the
# built binaries through VOLTREE_BIN_DIR.
function(voltree_test_suite name dir)
  file(GLOB srcs CONFIGURE_DEPENDS ${dir}/*_test.cc ${dir}/*_util.cc)
  if(NOT srcs)
    return()
  endif()
  add_executable(${name} ${srcs})
  target_link_libraries(${name} PRIVATE ${ARGN} GTest::gtest GTest::gtest_main)
  add_dependencies(${name} voltree_dicom)  # loaded on the first DICOM input
  target_compile_definitions(${name} PRIVATE
    VOLTREE_BIN_DIR="${CMAKE_BINARY_DIR}"
    VOLTREE_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  set(env "")
  if(VOLTREE_SANITIZE AND name MATCHES "^(render|compare|view)_tests$")
    # make test-asan: Mesa's llvmpipe keeps allocations to exit (not ours); leaks unchecked.
    set(env ENVIRONMENT "ASAN_OPTIONS=detect_leaks=0:abort_on_error=0")
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 900 LABELS ${name} ${env})
endfunction()

voltree_test_suite(storage_tests ${CMAKE_CURRENT_SOURCE_DIR}/storage voltree_storage gdcmMSFF TIFF::TIFF)
foreach(mod client daemon render integration compare view mpi)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${mod}/CMakeLists.txt)
    add_subdirectory(${mod})
  endif()
endforeach()
