# Benchmarks, one folder per module: every bench/<module>/CMakeLists.txt is added
# (modules named in VOLTREE_SKIP_MODULES are left out, as at the top level).
file(GLOB bench_children RELATIVE ${CMAKE_CURRENT_SOURCE_DIR} CONFIGURE_DEPENDS
     ${CMAKE_CURRENT_SOURCE_DIR}/*/CMakeLists.txt)
foreach(child ${bench_children})
  get_filename_component(mod ${child} DIRECTORY)
  if(NOT mod IN_LIST VOLTREE_SKIP_MODULES)
    add_subdirectory(${mod})
  endif()
endforeach()
