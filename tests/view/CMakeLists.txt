# voltree view in a real X server (Xvfb), with real input events (xdotool) and real
# voltreed processes: the viewer binary is the built `voltree view`.
voltree_test_suite(view_tests ${CMAKE_CURRENT_SOURCE_DIR} voltree_client voltree_storage)
target_include_directories(view_tests PRIVATE ${CMAKE_SOURCE_DIR}/tests)
add_dependencies(view_tests voltreed voltree)
