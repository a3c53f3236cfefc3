// voltree render: one image of an LOD cut of a store, ray cast on the GPU (headless EGL).
#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>

#include "client/block_source_factory.h"
#include "render/camera.h"
#include "render/gl_context.h"
#include "render/image.h"
#include "render/level_cut.h"
#include "render/renderer.h"
#include "storage/block_source.h"
#include "storage/store.h"
#include "storage/transfer_function.h"
#include "tools/command.h"

namespace voltree::tools {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// "WxH" with positive sides; anything else is a usage error.
bool parse_size(const std::string& s, int* w, int* h) {
  long long a = 0, b = 0;
  char x = 0, extra = 0;
  if (std::sscanf(s.c_str(), "%lld%c%lld%c", &a, &x, &b, &extra) != 3 || (x != 'x' && x != 'X')) {
    return false;
  }
  if (a < -1000000000LL || a > 1000000000LL || b < -1000000000LL || b > 1000000000LL) return false;
  *w = static_cast<int>(a);
  *h = static_cast<int>(b);
  return true;
}

int run_render(int argc, char** argv) {
  CLI::App app{"Render one image of an LOD cut of a store (GL ray casting, headless)."};
  std::string store_path, tf_name, view_text = "30,15,1", size_text = "512x512", out, socket;
  int64_t budget = 0;
  bool shading = false, json = false, single = false;
  double rate = 1.0;
  int batch = render::RenderOptions{}.batch;
  app.add_option("STORE", store_path, "store directory")->required();
  app.add_option("--tf", tf_name,
                 "transfer function: a preset (ct-bone, ct-skin-bone, mri) or a ParaView preset "
                 "JSON file")
      ->required();
  app.add_option("--view", view_text, "camera: azimuth,elevation (degrees),zoom")
      ->capture_default_str();
  app.add_option("--budget", budget, "blocks in the cut; 0 = every leaf (full resolution)")
      ->capture_default_str();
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
  CLI11_PARSE(app, argc, argv);

  int width = 0, height = 0;
  if (!parse_size(size_text, &width, &height)) {
    std::fprintf(stderr, "voltree render: --size: expected WxH, e.g. 512x512, got '%s'\n",
                 size_text.c_str());
    return 2;
  }
  if (width < 1 || height < 1) {
    return fail("render", Status::InvalidArgument("image size " + size_text +
                                                  " is impossible: both sides must be >= 1"));
  }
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
  render::VolumeGeometry geometry{layout, meta.spacing, meta.dtype};

  auto ctx = render::GlContext::Create();
  if (!ctx.ok()) return fail("render", ctx.status());
  render::RenderOptions options;
  options.shading = shading;
  options.sampling_rate = rate;
  options.batch = batch;
  auto renderer = render::Renderer::Create(**ctx, geometry, options);
  if (!renderer.ok()) return fail("render", renderer.status());
  render::Renderer& r = **renderer;
  Status st = r.set_transfer_function(*tf);
  if (!st.ok()) return fail("render", st);

  const int level = single ? layout.leaf_level() : render::level_for_budget(layout, budget);
  const std::vector<NodeId> cut = layout.level_nodes(level);
  const size_t cache_bytes = (cut.size() * 2 + 64) * static_cast<size_t>(layout.voxels_with_apron()) *
                             dtype_size(meta.dtype);
  std::unique_ptr<BlockSource> source = client::connect_or_local(**store, socket, cache_bytes);
  const render::Camera camera =
      render::Camera::Orbit(*view, geometry.extent(), width, height);
  constexpr std::chrono::minutes kWait{10};

  const auto t_blocks = Clock::now();
  Result<render::FrameStats> frame = Status::Internal("not drawn");
  double acquire_ms = 0;
  if (single) {
    st = render::load_single_volume(r, *source, kWait);
    if (!st.ok()) return fail("render", st);
    acquire_ms = ms_since(t_blocks);
    frame = r.draw_single(camera);
  } else {
    auto lease = source->acquire(cut);
    if (!lease.ok()) return fail("render", lease.status());
    st = (*lease)->wait_all(kWait);
    if (!st.ok()) return fail("render", st);
    acquire_ms = ms_since(t_blocks);
    frame = r.draw(camera, (*lease)->ready());
  }
  if (!frame.ok()) return fail("render", frame.status());
  auto image = r.read_image();
  if (!image.ok()) return fail("render", image.status());
  st = render::write_png(out, *image);
  if (!st.ok()) return fail("render", st);
  const double total_ms = ms_since(t_start);

  if (json) {
    nlohmann::json j{{"image", out},
                     {"width", width},
                     {"height", height},
                     {"view", view->ToString()},
                     {"tf", tf->name().empty() ? tf_name : tf->name()},
                     {"budget", budget},
                     {"mode", single ? "single-texture" : "blocks"},
                     {"level", level},
                     {"blocks", frame->blocks},
                     {"drawn", frame->drawn},
                     {"uploaded", frame->uploaded},
                     {"draw_calls", frame->draw_calls},
                     {"acquire_ms", acquire_ms},
                     {"upload_ms", frame->upload_seconds * 1e3},
                     {"draw_ms", frame->draw_seconds * 1e3},
                     {"total_ms", total_ms},
                     {"source", source->kind()},
                     {"gl_renderer", (*ctx)->renderer()},
                     {"egl_platform", (*ctx)->platform()}};
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf("wrote %s: %dx%d, %d blocks at level %d (%d drawn), draw %.1f ms, total %.0f ms (%s)\n",
                out.c_str(), width, height, frame->blocks, level, frame->drawn,
                frame->draw_seconds * 1e3, total_ms, (*ctx)->renderer().c_str());
  }
  return 0;
}

}  // namespace
VOLTREE_COMMAND("render", "render one image of an LOD cut (headless GL)", run_render);
}  // namespace voltree::tools
