// voltree render: one image of an LOD cut of a store, ray cast on the GPU (headless EGL).
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>

#include "cli/cli.h"
#include "client/block_source_factory.h"
#include "render/camera.h"
#include "render/frame.h"
#include "render/gl_context.h"
#include "render/image.h"
#include "render/lod.h"
#include "render/renderer.h"
#include "render/visibility.h"
#include "storage/block_source.h"
#include "storage/errors.h"
#include "storage/store.h"
#include "storage/transfer_function.h"
#include "tools/command.h"
#include "tools/reading_options.h"
#include "tools/render_json.h"

namespace voltree::tools {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

int run_render(int argc, char** argv) {
  CLI::App app{"Render one image of an LOD cut of a store (GL ray casting, headless)."};
  std::string store_path, tf_name, view_text = "30,15,1", size_text = "512x512", out, socket;
  int64_t budget = 0;
  bool shading = false, json = false, single = false;
  double rate = 1.0;
  int batch = render::RenderOptions{}.batch;
  ReadingOptions reading_options;
  std::string visibility_size_text;
  app.add_option("STORE", store_path, "store directory")->required();
  int time_step = -1;
  add_time_option(app, &time_step);
  app.add_option("--tf", tf_name,
                 "transfer function: a preset (ct-bone, ct-skin-bone, mri) or a ParaView preset "
                 "JSON file")
      ->required();
  app.add_option("--view", view_text, "camera: azimuth,elevation (degrees),zoom")
      ->capture_default_str();
  app.add_option("--budget", budget, "blocks in the cut; 0 = every leaf (full resolution)")
      ->capture_default_str();
  add_reading_options(app, &reading_options);
  app.footer(reading_help());
  app.add_option("--visibility-size", visibility_size_text,
                 "resolution of the visibility estimate WxH (default: the image's in tiles, at most 128 "
                 "on the longer side; render/visibility.h)");
  app.add_option("--size", size_text, "image size WxH")->capture_default_str();
  app.add_flag("--shading", shading, "gradient shading (headlight)");
  app.add_option("--socket", socket, "the daemon's socket (default: $XDG_RUNTIME_DIR); alone without one");
  app.add_option("--sampling-rate", rate, "samples per voxel along each ray (>= 1)")
      ->capture_default_str();
  app.add_option("--batch", batch, "blocks per draw call (0: one call)")->capture_default_str();
  app.add_flag("--single-texture", single,
               "reference mode: the whole volume at full resolution as one 3D texture");
  app.add_flag("--json", json, "print one JSON object");
  app.add_option("-o,--output", out, "output PNG")->required();
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (auto rc = apply_time("render", &store_path, time_step)) return *rc;

  const auto size = parse_wxh(size_text);
  if (!size) {
    return cli::usage_error(app, "--size: expected WxH with sides 1-16384, e.g. 512x512, got '" +
                                     size_text + "'");
  }
  const int width = size->w, height = size->h;
  // The estimate's camera: the image's, its pixels in tiles (VisibilityOptions), or exactly
  // --visibility-size.
  int vis_width = width, vis_height = height;
  render::VisibilityOptions vis_options;
  if (!visibility_size_text.empty()) vis_options.max_resolution = 0;
  if (!visibility_size_text.empty()) {
    const auto vis = parse_wxh(visibility_size_text);
    if (!vis) {
      return cli::usage_error(app, "--visibility-size: expected WxH, got '" + visibility_size_text + "'");
    }
    vis_width = vis->w;
    vis_height = vis->h;
  }
  const auto reading = resolve_reading(reading_options);
  if (!reading.ok()) return cli::usage_error(app, reading.status().message());
  if (budget < 0) return fail("render", Status::InvalidArgument("--budget must be >= 0"));
  auto view = render::parse_view(view_text);
  if (!view.ok()) return fail("render", view.status());
  auto tf = TransferFunction::Load(tf_name);
  if (!tf.ok()) return fail("render", tf.status());

  const auto t_start = Clock::now();
  auto store = Store::Open(store_path);
  if (!store.ok()) return fail("render", store.status().WithContext("opening " + store_path));
  const StoreMeta& meta = (*store)->meta();
  const Layout& layout = (*store)->layout();
  *tf = tf->in_stored_units(meta.scale_slope, meta.scale_inter);  // the TF is in data units

  auto ctx = render::GlContext::Create();
  if (!ctx.ok()) return fail("render", ctx.status());
  const int64_t max_blocks = budget > 0 ? budget : layout.grid(layout.leaf_level()).count();
  const size_t cache_bytes = (static_cast<size_t>(max_blocks) * 2 + 64) *
                             static_cast<size_t>(layout.voxels_with_apron()) * dtype_size(meta.dtype);
  auto opened_source = client::connect_or_local(**store, socket, cache_bytes);
  if (!opened_source.ok()) return fail("render", opened_source.status());
  std::unique_ptr<BlockSource> source = std::move(opened_source).value();

  // The frame pipeline (render/frame.h): the TF sampled once and shared by the renderer, the
  // errors, the LOD and the visibility; then one frame.
  render::FramePipelineOptions options;
  options.render.shading = shading;
  options.render.sampling_rate = rate;
  options.render.batch = batch;
  options.visibility = vis_options;
  auto pipeline = render::FramePipeline::Create(**ctx, **store, *source, options);
  if (!pipeline.ok()) return fail("render", pipeline.status());
  Status st = (*pipeline)->set_transfer_function(*tf);
  if (!st.ok()) return fail("render", st);
  render::FrameRequest request;
  request.view = *view;
  request.width = width;
  request.height = height;
  request.budget = budget;
  request.reading = *reading;
  if (!visibility_size_text.empty()) {
    request.visibility_width = vis_width;
    request.visibility_height = vis_height;
  }
  request.single_texture = single;
  auto frame = (*pipeline)->render(request);
  if (!frame.ok()) return fail("render", frame.status());
  const int level = frame->level;
  auto image = (*pipeline)->read_image();
  if (!image.ok()) return fail("render", image.status());
  st = render::write_png(out, *image);
  if (!st.ok()) return fail("render", st);
  const double total_ms = ms_since(t_start);

  if (json) {
    const nlohmann::json j = render_json({out, tf->name().empty() ? tf_name : tf->name(), &request,
                                          &*frame, total_ms, source.get(), socket, ctx->get()});
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf("wrote %s: %dx%d, %d blocks at level %d (%d drawn), draw %.1f ms, total %.0f ms (%s)\n"
                "blocks from %s\n",
                out.c_str(), width, height, frame->stats.blocks, level, frame->stats.drawn,
                frame->stats.draw_seconds * 1e3, total_ms, (*ctx)->renderer().c_str(),
                client::describe_source(*source, socket).c_str());
  }
  return 0;
}

}  // namespace
VOLTREE_COMMAND("render", "render one image of an LOD cut (headless GL)", run_render);
}  // namespace voltree::tools
