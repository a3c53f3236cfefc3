# One binary, `voltree`; every tools/cmd_*.cc registers one sub-command (command.h).
file(GLOB TOOL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
add_executable(voltree ${TOOL_SOURCES})
target_link_libraries(voltree PRIVATE voltree_storage CLI11::CLI11 spdlog::spdlog)
foreach(lib voltree_client voltree_render voltree_daemon_lib)
  if(TARGET ${lib})
    target_link_libraries(voltree PRIVATE ${lib})
  endif()
endforeach()
