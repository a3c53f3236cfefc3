# The render tests: real GL through EGL (Mesa llvmpipe in CI). The command-line tests run
# the built `voltree` from VOLTREE_BIN_DIR (built by the same `make test`).
voltree_test_suite(render_tests ${CMAKE_CURRENT_SOURCE_DIR} voltree_render)
