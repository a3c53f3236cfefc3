# The client library: the protocol (protocol.h, shared with the daemon), the connection,
# the read-only segment view, the daemon BlockSource and connect_or_local().
file(GLOB CLIENT_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
add_library(voltree_client STATIC ${CLIENT_SOURCES})
target_link_libraries(voltree_client
  PUBLIC voltree_storage Boost::headers spdlog::spdlog Threads::Threads rt)
