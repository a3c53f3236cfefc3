# Multi-process and fault tests: real voltreed processes, real client processes.
voltree_test_suite(integration_tests ${CMAKE_CURRENT_SOURCE_DIR} voltree_client
                   voltree_daemon_lib voltree_storage voltree_render)
target_include_directories(integration_tests PRIVATE ${CMAKE_SOURCE_DIR}/tests)
add_dependencies(integration_tests voltreed voltree voltree-mpi)
