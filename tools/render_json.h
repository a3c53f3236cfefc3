// The JSON object `voltree render --json` prints for one frame, shared with `voltree compare`
// (which renders in-process through the same FramePipeline) so that its rows read the same
// fields either way.
#pragma once

#include <nlohmann/json.hpp>
#include <string>

#include "render/frame.h"
#include "render/gl_context.h"
#include "storage/block_source.h"

namespace voltree::tools {

struct RenderJsonInput {
  std::string image;          // the PNG written
  std::string tf;             // the TF's name as the user gave it (or its own name)
  const render::FrameRequest* request = nullptr;
  const render::FrameReport* report = nullptr;
  double total_ms = 0;        // the whole command (render) or the whole job (compare)
  const BlockSource* source = nullptr;
  std::string socket;         // as given ("" = the default)
  const render::GlContext* context = nullptr;
};

nlohmann::json render_json(const RenderJsonInput& in);

// What a command that drew `store_path` says of the blocks it could not rebuild
// (FramePipeline::damaged), in one line; "" when there were none.
std::string damage_warning(const render::FramePipeline& pipeline, const std::string& store_path);

}  // namespace voltree::tools
