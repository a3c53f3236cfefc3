# Benchmarks, one folder per module: every bench/<module>/CMakeLists.txt is added.
file(GLOB bench_children RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} CONFIGURE_DEPENDS
     ${CMAKE_CURRENT_SOURCE_DIR}/*/CMakeLists.txt)
foreach(child ${bench_children})
  get_filename_component(mod ${child} DIRECTORY)
  add_subdirectory(${mod})
endforeach()
