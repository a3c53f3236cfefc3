# voltreed's parts in-process: LFU policy and trace simulation, slot table, disk tier,
# segment, and the cache state machine over a real store and real workers.
voltree_test_suite(daemon_tests ${CMAKE_CURRENT_SOURCE_DIR} voltree_daemon_lib voltree_client
                   voltree_storage)
target_include_directories(daemon_tests PRIVATE ${CMAKE_SOURCE_DIR}/tests)
add_dependencies(daemon_tests voltree)
