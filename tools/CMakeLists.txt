# What `voltree` shares with `voltree-mpi` (mpi/): the command registry, --time, the render
# command's options and its JSON.
set(TOOL_COMMON_SOURCES command.cc time_option.cc reading_options.cc render_options.cc render_json.cc)
add_library(voltree_tool_common STATIC ${TOOL_COMMON_SOURCES})
target_link_libraries(voltree_tool_common PUBLIC voltree_cli voltree_client voltree_render voltree_storage
                                                 CLI11::CLI11 nlohmann_json::nlohmann_json)

# One binary, `voltree`; every tools/cmd_*.cc registers one sub-command (command.h).
file(GLOB TOOL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
list(TRANSFORM TOOL_COMMON_SOURCES PREPEND ${CMAKE_CURRENT_SOURCE_DIR}/)
list(REMOVE_ITEM TOOL_SOURCES ${TOOL_COMMON_SOURCES})
add_executable(voltree ${TOOL_SOURCES})
add_dependencies(voltree voltree_dicom)  # storage/reader_dicom_loader.cc loads it
target_link_libraries(voltree PRIVATE voltree_tool_common voltree_cli voltree_client voltree_render
                                      voltree_storage spdlog::spdlog)

# `voltree view`: Dear ImGui's GLFW and OpenGL 3 backends, from libimgui-dev's sources, GL
# through libepoxy (the renderer's loader) instead of the backend's own gl3w copy.
set(IMGUI_BACKENDS_DIR /usr/share/doc/libimgui-dev/examples/backends CACHE PATH
    "where imgui_impl_glfw.cpp and imgui_impl_opengl3.cpp are (Debian: libimgui-dev)")
foreach(f imgui_impl_glfw.cpp imgui_impl_opengl3.cpp)
  if(NOT EXISTS ${IMGUI_BACKENDS_DIR}/${f})
    message(FATAL_ERROR "${IMGUI_BACKENDS_DIR}/${f} not found: install libimgui-dev "
                        "(scripts/install-deps.sh) or set IMGUI_BACKENDS_DIR")
  endif()
endforeach()
add_library(voltree_imgui_backends STATIC ${IMGUI_BACKENDS_DIR}/imgui_impl_glfw.cpp
                                          ${IMGUI_BACKENDS_DIR}/imgui_impl_opengl3.cpp)
target_include_directories(voltree_imgui_backends PUBLIC /usr/include/imgui/backends)
target_compile_definitions(voltree_imgui_backends PUBLIC GLFW_INCLUDE_NONE
                           PRIVATE IMGUI_IMPL_OPENGL_LOADER_CUSTOM)
# Third-party code: its warnings are not ours.
target_compile_options(voltree_imgui_backends PRIVATE -w -include epoxy/gl.h)
target_link_libraries(voltree_imgui_backends PUBLIC PkgConfig::IMGUI PkgConfig::GLFW PkgConfig::EPOXY)
target_link_libraries(voltree PRIVATE voltree_imgui_backends)
