# voltreed: the block cache daemon. The library holds everything but main() so that the
# tools (voltree stat/warm share nothing with it but the protocol) and tests can link it.
file(GLOB DAEMON_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
list(REMOVE_ITEM DAEMON_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/main.cc)
add_library(voltree_daemon_lib STATIC ${DAEMON_SOURCES})
target_link_libraries(voltree_daemon_lib
  PUBLIC voltree_storage Boost::headers spdlog::spdlog Threads::Threads rt
  PRIVATE PkgConfig::XXHASH)

add_executable(voltreed main.cc)
target_link_libraries(voltreed PRIVATE voltree_daemon_lib voltree_cli)
if(VOLTREE_TSAN)
  # The segment header's release fence publishes it to other processes, which ThreadSanitizer
  # does not see anyway; GCC warns (-Wtsan, fatal under -Werror) that it cannot model a fence.
  set_source_files_properties(segment.cc PROPERTIES COMPILE_OPTIONS -Wno-tsan)
endif()
