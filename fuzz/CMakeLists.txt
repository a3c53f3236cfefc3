# libFuzzer targets (`make fuzz`, fuzz/run.sh): configured only with -DVOLTREE_FUZZ=ON and
# clang, in a build directory of their own; every library is built with ASan and UBSan
# (top-level CMakeLists.txt) and the targets link libFuzzer's main.
set(FUZZ_TARGETS fuzz_wire fuzz_store_values fuzz_tf_json fuzz_readers)
foreach(t ${FUZZ_TARGETS})
  add_executable(${t} ${t}.cc)
  target_link_libraries(${t} PRIVATE voltree_storage Boost::headers)
  target_link_options(${t} PRIVATE -fsanitize=fuzzer)
  add_dependencies(${t} voltree_dicom)  # fuzz_readers reaches the DICOM reader
endforeach()
# fuzz_server: a live daemon in the process, serving the test data's CT crop.
add_executable(fuzz_server fuzz_server.cc)
target_link_libraries(fuzz_server PRIVATE voltree_daemon_lib)
target_link_options(fuzz_server PRIVATE -fsanitize=fuzzer)
target_compile_definitions(fuzz_server PRIVATE
  VOLTREE_FUZZ_STORE="${CMAKE_SOURCE_DIR}/tests/data/ct_crop_format2.voltree")
add_executable(make_seeds make_seeds.cc)
target_link_libraries(make_seeds PRIVATE voltree_storage ZLIB::ZLIB Boost::headers)
add_custom_target(fuzz_all DEPENDS ${FUZZ_TARGETS} fuzz_server make_seeds)
