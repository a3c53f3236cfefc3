# The client library: wire codec, id checks, the daemon BlockSource and connect_or_local
# (the last two against real voltreed processes: the binary is built first).
voltree_test_suite(client_tests ${CMAKE_CURRENT_SOURCE_DIR} voltree_client voltree_storage)
target_include_directories(client_tests PRIVATE ${CMAKE_SOURCE_DIR}/tests)
add_dependencies(client_tests voltreed voltree)
