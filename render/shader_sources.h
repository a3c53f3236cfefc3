// The GLSL sources of shaders/*.glsl, embedded into the binary at build time
// (render/embed_shaders.cmake), so that no shader text lives in C++ and the tools run from
// any directory. Names are the file names, e.g. "raycast.frag.glsl".
#pragma once

#include <optional>
#include <string_view>
#include <vector>

namespace voltree::render {

// The source text of one embedded shader, or nullopt. The view is valid for the whole run.
std::optional<std::string_view> shader_source(std::string_view name);
// Every embedded shader, in build order.
std::vector<std::string_view> shader_names();

}  // namespace voltree::render
