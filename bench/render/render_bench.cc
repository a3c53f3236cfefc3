// Renderer benchmark: frame time of cuts of given sizes at given image sizes, for several
// draw-call batchings (bench/render/run.sh prints the table; docs/bench/render.md has the
// numbers), the single-texture reference at full resolution, and the upload time per block.
//
// Cuts: refined breadth-first from the root (a node's 8 children replace it) until the cut
// holds at least N blocks: mixed-level cuts like the LOD selection's, covering the volume.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <deque>
#include <nlohmann/json.hpp>
#include <sstream>

#include "render/brick_pool.h"
#include "render/camera.h"
#include "render/gl_context.h"
#include "render/renderer.h"
#include "render/single_volume.h"
#include "storage/block_source.h"
#include "storage/store.h"
#include "storage/transfer_function.h"

namespace voltree::render {
namespace {

using Clock = std::chrono::steady_clock;

std::vector<int> parse_list(const std::string& s) {
  std::vector<int> out;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) out.push_back(std::stoi(item));
  return out;
}

std::vector<NodeId> breadth_first_cut(const Layout& layout, size_t n) {
  std::deque<NodeId> cut{layout.root()};
  while (cut.size() < n) {
    // Refine the coarsest node first (front of the queue); leaves stay.
    size_t i = 0;
    while (i < cut.size() && layout.is_leaf(cut[i])) ++i;
    if (i == cut.size()) break;
    const NodeId node = cut[i];
    cut.erase(cut.begin() + static_cast<std::ptrdiff_t>(i));
    NodeId kids[8];
    const int k = layout.children(node, kids);
    for (int j = 0; j < k; ++j) cut.push_back(kids[j]);
  }
  return {cut.begin(), cut.end()};
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : v[v.size() / 2];
}

int run(int argc, char** argv) {
  CLI::App app{"voltree renderer benchmark"};
  std::string store_path, tf_name = "mri", sizes_s = "512,1024", cuts_s = "50,200,1000",
                          batches_s = "0,1,16,64", view_s = "30,20,1";
  int frames = 3;
  bool shading = false;
  app.add_option("--store", store_path)->required();
  app.add_option("--tf", tf_name);
  app.add_option("--sizes", sizes_s, "square image sides");
  app.add_option("--cuts", cuts_s, "cut sizes (blocks)");
  app.add_option("--batches", batches_s, "blocks per draw call (0 = one call)");
  app.add_option("--view", view_s);
  app.add_option("--frames", frames, "timed frames per setting (median)");
  app.add_flag("--shading", shading);
  CLI11_PARSE(app, argc, argv);

  auto store = Store::Open(store_path);
  if (!store.ok()) {
    std::fprintf(stderr, "%s\n", store.status().ToString().c_str());
    return 1;
  }
  const Layout& layout = (*store)->layout();
  const StoreMeta& meta = (*store)->meta();
  auto tf = TransferFunction::Load(tf_name);
  auto view = parse_view(view_s);
  auto ctx = GlContext::Create();
  if (!tf.ok() || !view.ok() || !ctx.ok()) {
    std::fprintf(stderr, "setup failed: %s %s %s\n", tf.status().ToString().c_str(),
                 view.status().ToString().c_str(), ctx.status().ToString().c_str());
    return 1;
  }
  VolumeGeometry geometry{layout, meta.spacing, meta.dtype, meta.value_min, meta.value_max};
  RenderOptions options;
  options.shading = shading;
  auto renderer = Renderer::Create(**ctx, geometry, options);
  if (!renderer.ok() || !(*renderer)->set_transfer_function(*tf).ok()) {
    std::fprintf(stderr, "renderer: %s\n", renderer.status().ToString().c_str());
    return 1;
  }
  Renderer& r = **renderer;
  const std::vector<int> sizes = parse_list(sizes_s), cuts = parse_list(cuts_s),
                         batches = parse_list(batches_s);
  const size_t block_bytes = static_cast<size_t>(layout.voxels_with_apron()) * dtype_size(meta.dtype);
  std::unique_ptr<BlockSource> source = make_local_block_source(**store, block_bytes * (layout.node_count() + 16));
  nlohmann::json header{{"kind", "setup"},
                        {"store", store_path},
                        {"dims", meta.dims.ToString()},
                        {"block", meta.block.ToString()},
                        {"nodes", layout.node_count()},
                        {"gl_renderer", (*ctx)->renderer()},
                        {"egl_platform", (*ctx)->platform()},
                        {"tf", tf_name},
                        {"view", view->ToString()},
                        {"shading", shading}};
  std::printf("%s\n", header.dump().c_str());

  for (int n : cuts) {
    const std::vector<NodeId> cut = breadth_first_cut(layout, static_cast<size_t>(n));
    auto lease = source->acquire(cut);
    if (!lease.ok() || !(*lease)->wait_all(std::chrono::minutes(10)).ok()) {
      std::fprintf(stderr, "acquire failed\n");
      return 1;
    }
    const std::vector<BlockView>& views = (*lease)->ready();
    std::vector<int> per_level(layout.levels(), 0);
    for (NodeId id : cut) per_level[id.level()]++;

    // Upload: a fresh pool, every block copied once, finished on the GPU.
    {
      auto pool = BrickPool::Create(meta.dtype, layout.apron_dims(), static_cast<int>(views.size()),
                                    (*ctx)->max_3d_texture_size(), texel_map(meta.dtype, meta.value_min, meta.value_max));
      std::vector<const BlockView*> ptrs;
      for (const BlockView& v : views) ptrs.push_back(&v);
      std::vector<int> slots;
      glFinish();
      const auto t0 = Clock::now();
      if (!pool.ok() || !(*pool)->make_resident(ptrs, &slots).ok()) return 1;
      glFinish();
      const double s = std::chrono::duration<double>(Clock::now() - t0).count();
      nlohmann::json j{{"kind", "upload"},
                       {"blocks", views.size()},
                       {"block_bytes", block_bytes},
                       {"seconds", s},
                       {"us_per_block", 1e6 * s / views.size()},
                       {"mb_per_s", views.size() * block_bytes / s / 1e6}};
      std::printf("%s\n", j.dump().c_str());
    }
    for (int size : sizes) {
      const Camera cam = Camera::Orbit(*view, geometry.extent(), size, size);
      for (int batch : batches) {
        r.set_batch(batch);
        auto warm = r.draw(cam, views);  // uploads into the renderer's pool (first time)
        if (!warm.ok()) {
          std::fprintf(stderr, "draw: %s\n", warm.status().ToString().c_str());
          return 1;
        }
        std::vector<double> t;
        int drawn = 0, calls = 0;
        for (int f = 0; f < frames; ++f) {
          auto fr = r.draw(cam, views);
          if (!fr.ok()) return 1;
          t.push_back(fr->draw_seconds + fr->upload_seconds);
          drawn = fr->drawn;
          calls = fr->draw_calls;
        }
        nlohmann::json j{{"kind", "frame"},  {"size", size},   {"blocks", views.size()},
                         {"per_level", per_level}, {"drawn", drawn}, {"batch", batch},
                         {"draw_calls", calls}, {"ms", 1e3 * median(t)},
                         {"fps", 1.0 / median(t)}};
        std::printf("%s\n", j.dump().c_str());
        std::fflush(stdout);
      }
    }
  }
  // The single-texture reference at full resolution.
  {
    Status st = load_single_volume(r, *source, std::chrono::minutes(10));
    if (!st.ok()) {
      std::fprintf(stderr, "single: %s\n", st.ToString().c_str());
      return 1;
    }
    for (int size : sizes) {
      const Camera cam = Camera::Orbit(*view, geometry.extent(), size, size);
      std::vector<double> t;
      for (int f = 0; f < frames; ++f) {
        auto fr = r.draw_single(cam);
        if (!fr.ok()) return 1;
        t.push_back(fr->draw_seconds);
      }
      nlohmann::json j{{"kind", "single"}, {"size", size}, {"ms", 1e3 * median(t)},
                       {"fps", 1.0 / median(t)}};
      std::printf("%s\n", j.dump().c_str());
    }
  }
  return 0;
}

}  // namespace
}  // namespace voltree::render

int main(int argc, char** argv) { return voltree::render::run(argc, argv); }
