# voltree compare end to end: real synth, import, render and diff binaries (VOLTREE_BIN_DIR).
voltree_test_suite(compare_tests ${CMAKE_CURRENT_SOURCE_DIR} voltree_storage)
