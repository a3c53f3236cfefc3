#include "tools/render_options.h"

#include <algorithm>

#include "cli/cli.h"
#include "client/protocol.h"
#include "render/camera.h"
#include "storage/errors.h"
#include "storage/output_path.h"
#include "tools/command.h"

namespace voltree::tools {

void add_render_flags(CLI::App& app, RenderFlags* f) {
  app.add_option("STORE", f->store_path, "store directory")->required();
  add_time_option(app, &f->time_step);
  app.add_option("--tf", f->tf_name,
                 "transfer function: a preset (ct-bone, ct-skin-bone, mri) or a ParaView preset "
                 "JSON file")
      ->required();
  app.add_option("--view", f->view_text, "camera: azimuth,elevation (degrees),zoom")
      ->capture_default_str();
  app.add_option("--budget", f->budget, "blocks in the cut; 0 = every leaf (full resolution)")
      ->capture_default_str();
  add_reading_options(app, &f->reading);
  app.footer(reading_help());
  app.add_option("--visibility-size", f->visibility_size_text,
                 "resolution of the visibility estimate WxH (default: the image's in tiles, at most 128 "
                 "on the longer side; render/visibility.h)");
  app.add_option("--size", f->size_text, "image size WxH")->capture_default_str();
  app.add_flag("--shading", f->shading, "gradient shading (headlight)");
  app.add_option("--socket", f->socket, std::string("the daemon's socket (default ") + client::wire::kDefaultSocketHelp + "); alone without one")
      ->check(cli::NonEmptyPath());
  app.add_option("--sampling-rate", f->rate, "samples per voxel along each ray (1-64)")
      ->capture_default_str();
  app.add_option("--batch", f->batch, "blocks per draw call (0: one call)")->capture_default_str();
  add_gpu_pool_option(app, &f->gpu_pool_text);
  add_tables_cache_option(app, &f->tables_cache_text);
  app.add_option("--stream-blocks", f->stream_blocks,
                 "the most blocks acquired at once: a larger cut is drawn in front-to-back parts of this "
                 "many (0: as many as the source allows, the daemon's cache share)")
      ->capture_default_str();
  app.add_flag("--single-texture", f->single,
               "reference mode: the whole volume at full resolution as one 3D texture");
  app.add_flag("--json", f->json, "print one JSON object");
  app.add_option("-o,--output", f->out, "output PNG")->check(cli::PngPath())->required();
}

std::optional<int> resolve_render_flags(const char* command, const CLI::App& app, RenderFlags* f,
                                        RenderPlan* plan) {
  if (auto rc = apply_time(command, &f->store_path, f->time_step)) return *rc;
  const auto size = parse_wxh(f->size_text);
  if (!size) {
    return cli::usage_error(app, "--size: expected WxH with sides 1-16384, e.g. 512x512, got '" +
                                     f->size_text + "'");
  }
  render::FrameRequest& request = plan->request;
  request.width = size->w;
  request.height = size->h;
  // The estimate's camera: the image's, its pixels in tiles (VisibilityOptions), or exactly
  // --visibility-size.
  render::VisibilityOptions vis_options;
  if (!f->visibility_size_text.empty()) {
    const auto vis = parse_wxh(f->visibility_size_text);
    if (!vis) {
      return cli::usage_error(app, "--visibility-size: expected WxH, got '" + f->visibility_size_text + "'");
    }
    vis_options.max_resolution = 0;
    request.visibility_width = vis->w;
    request.visibility_height = vis->h;
  }
  const auto reading = resolve_reading(f->reading);
  if (!reading.ok()) return cli::usage_error(app, reading.status().message());
  // Malformed values are usage errors (2), as voltree view says them, before any work.
  if (f->budget < 0) return cli::usage_error(app, "--budget must be >= 0");
  if (f->stream_blocks < 0) return cli::usage_error(app, "--stream-blocks must be >= 0");
  if (!(f->rate >= 1.0) || f->rate > 64) return cli::usage_error(app, "--sampling-rate must be in [1, 64]");
  if (f->batch < 0) return cli::usage_error(app, "--batch must be >= 0");
  if (!resolve_gpu_pool(app, f->gpu_pool_text, &plan->options.render.pool_bytes)) return 2;
  if (!resolve_tables_cache(app, f->tables_cache_text, &plan->options.tables_cache_bytes)) return 2;
  plan->options.stream_blocks = f->stream_blocks;
  auto view = render::parse_view(f->view_text);
  if (!view.ok()) return cli::usage_error(app, view.status().message());
  // As export's: the image replaces only a regular file, never the store or a file in it
  // (-o STORE/data.mdb overwrote the store it had just read), nor the TF file it reads.
  if (Status out = check_output_path(f->out, {f->store_path, f->tf_name}); !out.ok()) return fail(command, out);
  auto tf = TransferFunction::Load(f->tf_name);
  if (!tf.ok()) return fail(command, tf.status());
  plan->tf = std::move(tf).value();
  request.view = *view;
  request.budget = f->budget;
  request.reading = *reading;
  request.single_texture = f->single;
  plan->options.render.shading = f->shading;
  plan->options.render.sampling_rate = f->rate;
  plan->options.render.batch = f->batch;
  plan->options.visibility = vis_options;
  return std::nullopt;
}

void add_gpu_pool_option(CLI::App& app, std::string* text) {
  app.add_option("--gpu-pool", *text,
                 "the brick pool's budget on the GPU, e.g. 512M, 4G (default: half the free video memory "
                 "where the driver says, else 256M); a larger cut is drawn in passes");
}

namespace {

// A size flag from `min_mib` MiB to 1P ("" leaves *bytes as it is); false after a usage error.
bool resolve_size(const CLI::App& app, const char* flag, const std::string& text, uint64_t min_mib,
                  int64_t* bytes) {
  if (text.empty()) return true;
  uint64_t b = 0;
  if (!cli::size_option(app, flag, text, &b)) return false;
  if (b < (min_mib << 20) || b > (uint64_t{1} << 50)) {
    cli::usage_error(app, std::string(flag) + ": expected " + std::to_string(min_mib) + "M to 1P, got '" + text + "'");
    return false;
  }
  *bytes = static_cast<int64_t>(b);
  return true;
}

}  // namespace

bool resolve_gpu_pool(const CLI::App& app, const std::string& text, int64_t* pool_bytes) {
  return resolve_size(app, "--gpu-pool", text, 1, pool_bytes);
}

void add_tables_cache_option(CLI::App& app, std::string* text) {
  app.add_option("--tables-cache", *text,
                 "the most memory the image errors' summary-table cache grows to, e.g. 512M, 4G "
                 "(default: " + std::to_string(ErrorModel::DefaultCacheMaxBytes() >> 20) +
                     "M here, 4G or an eighth of RAM); the other metrics read no table");
}

bool resolve_tables_cache(const CLI::App& app, const std::string& text, int64_t* bytes) {
  return resolve_size(app, "--tables-cache", text, 16, bytes);  // the cache starts at 16 MiB
}

size_t render_cache_bytes(const Store& store, int64_t budget) {
  const Layout& layout = store.layout();
  const int64_t max_blocks = budget > 0 ? budget : layout.grid(layout.leaf_level()).count();
  const size_t want = (static_cast<size_t>(max_blocks) * 2 + 64) * static_cast<size_t>(layout.voxels_with_apron()) *
                      dtype_size(store.meta().dtype);
  return std::min(want, kMaxRenderCacheBytes);
}

}  // namespace voltree::tools
