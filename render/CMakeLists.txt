# voltree_render: EGL/GL context, brick pool, ray caster, camera, images and ΔE metrics.
file(GLOB RENDER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
file(GLOB SHADER_FILES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/shaders/*.glsl)
list(SORT SHADER_FILES)

# GLSL is embedded at build time: every shaders/*.glsl becomes a byte array in one
# generated source (embed_shaders.cmake), rebuilt when a shader changes.
set(SHADER_CC ${CMAKE_CURRENT_BINARY_DIR}/embedded_shaders.cc)
add_custom_command(
  OUTPUT ${SHADER_CC}
  COMMAND ${CMAKE_COMMAND} -DOUT=${SHADER_CC} "-DSOURCES=${SHADER_FILES}"
          -P ${CMAKE_CURRENT_SOURCE_DIR}/embed_shaders.cmake
  DEPENDS ${SHADER_FILES} ${CMAKE_CURRENT_SOURCE_DIR}/embed_shaders.cmake
  COMMENT "Embedding shaders/*.glsl"
  VERBATIM)

add_library(voltree_render STATIC ${RENDER_SOURCES} ${SHADER_CC})
target_link_libraries(voltree_render
  PUBLIC voltree_storage PkgConfig::EPOXY
  PRIVATE PkgConfig::EGL PNG::PNG ZLIB::ZLIB)
