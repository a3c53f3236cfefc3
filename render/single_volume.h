// The reference mode of `voltree render --single-texture`: the whole volume at full
// resolution in one 3D texture, drawn by Renderer::draw_single.
#pragma once

#include <chrono>

#include "render/renderer.h"
#include "storage/block_source.h"

namespace voltree::render {

// Acquires every leaf of the renderer's volume from `source` (waiting up to `timeout`),
// assembles them into one volume and uploads it. Errors: the source's (Unavailable on
// timeout) and the renderer's.
Status load_single_volume(Renderer& renderer, BlockSource& source, std::chrono::milliseconds timeout);

}  // namespace voltree::render
