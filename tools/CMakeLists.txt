# One binary, `voltree`; every tools/cmd_*.cc registers one sub-command (command.h).
file(GLOB TOOL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
add_executable(voltree ${TOOL_SOURCES})
target_link_libraries(voltree PRIVATE voltree_cli voltree_client voltree_render voltree_storage
                                      spdlog::spdlog)
