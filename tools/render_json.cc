#include "tools/render_json.h"

#include "client/block_source_factory.h"
#include "render/lod.h"

namespace voltree::tools {

nlohmann::json render_json(const RenderJsonInput& in) {
  const render::FrameRequest& rq = *in.request;
  const render::FrameReport& r = *in.report;
  const render::LodReading& reading = rq.reading;
  const auto preset = render::preset_of(reading);
  return nlohmann::json{{"image", in.image},
                        {"width", rq.width},
                        {"height", rq.height},
                        {"view", rq.view.ToString()},
                        {"tf", in.tf},
                        {"budget", rq.budget},
                        {"mode", rq.single_texture ? "single-texture" : "blocks"},
                        {"level", r.level},
                        // The preset's name, or "custom" where a flag changed it; "reading"
                        // names every factor either way.
                        {"metric", preset ? render::lod_metric_name(*preset) : "custom"},
                        {"reading",
                         {{"label", render::reading_label(reading)},
                          {"error", error_metric_name(reading.error)},
                          {"emission", render::lod_emission_name(reading.emission)},
                          {"thickness", render::lod_thickness_name(reading.thickness)},
                          {"area", reading.area},
                          {"visibility", reading.visibility}}},
                        {"visibility", reading.visibility && !rq.single_texture && rq.budget != 0 &&
                                           rq.cut == nullptr},
                        {"blocks_per_level", r.blocks_per_level},
                        {"errors_ms", r.errors_ms},
                        {"visibility_ms", r.visibility_ms},
                        {"prioritise_ms", r.prioritise_ms},
                        {"render_ms", r.render_ms()},
                        {"blocks", r.stats.blocks},
                        {"drawn", r.stats.drawn},
                        {"uploaded", r.stats.uploaded},
                        {"draw_calls", r.stats.draw_calls},
                        {"batches", r.batches},           // leases the cut was streamed in
                        {"damaged", r.damaged},           // cut blocks drawn by a parent: damaged data
                        {"pool_passes", r.stats.passes},  // brick-pool fills
                        {"acquire_ms", r.acquire_ms},
                        {"upload_ms", r.stats.upload_seconds * 1e3},
                        {"draw_ms", r.stats.draw_seconds * 1e3},
                        {"total_ms", in.total_ms},
                        {"source", in.source->kind()},
                        {"source_detail", client::describe_source(*in.source, in.socket)},
                        {"gl_renderer", in.context->renderer()},
                        {"egl_platform", in.context->platform()}};
}

std::string damage_warning(const render::FramePipeline& pipeline, const std::string& store_path) {
  const size_t n = pipeline.damaged().size();
  if (n == 0) return "";
  return std::to_string(n) + (n == 1 ? " block" : " blocks") + " of " + store_path + " cannot be rebuilt; the block " +
         "above is drawn in " + (n == 1 ? "its" : "their") + " place, one level coarser: " + pipeline.damage().message();
}

}  // namespace voltree::tools
