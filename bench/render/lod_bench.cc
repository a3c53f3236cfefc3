// LOD benchmarks (docs/bench/lod.md): prioritisation of every node of a store in blocks/s
// (paper: 19.1k blocks/s; target >= 2 M/s), and visibility estimation at 256^2 .. 1024^2,
// GPU (row-scan and doubling SAT) against CPU at the full resolution, and the default
// estimate (the view's pixels in tiles, at most --max-resolution across) beside it with its
// change in ν against the full one, in one run (target <= 20 ms at 512^2).
//
//   voltree_bench_lod --store ct.voltree --store synth.voltree [--tf ct-bone] [--repeat 9]
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <iterator>
#include <memory>
#include <string>
#include <vector>

#include "render/camera.h"
#include "render/gl_context.h"
#include "render/lod.h"
#include "render/visibility.h"
#include "storage/block_source.h"
#include "storage/errors.h"
#include "storage/store.h"
#include "storage/transfer_function.h"

namespace voltree::render {
namespace {

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}
double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

int run(int argc, char** argv) {
  CLI::App app{"LOD selection and visibility benchmarks"};
  std::vector<std::string> stores;
  std::string tf_name = "ct-bone";
  int repeat = 9;
  std::vector<int> sizes{256, 512, 768, 1024};
  double front = 1.0;
  int max_resolution = VisibilityOptions{}.max_resolution;
  app.add_option("--store", stores, "store(s)")->required();
  app.add_option("--tf", tf_name, "transfer function")->capture_default_str();
  app.add_option("--repeat", repeat, "repetitions (median)")->capture_default_str();
  app.add_option("--sizes", sizes, "visibility resolutions (square)");
  app.add_option("--front", front, "front fraction of the slices")->capture_default_str();
  app.add_option("--max-resolution", max_resolution, "the tiled estimate's longer side")
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  auto tf = TransferFunction::Load(tf_name);
  if (!tf.ok()) {
    std::fprintf(stderr, "%s\n", tf.status().ToString().c_str());
    return 1;
  }
  auto ctx = GlContext::Create();
  if (!ctx.ok()) {
    std::fprintf(stderr, "%s\n", ctx.status().ToString().c_str());
    return 1;
  }
  std::printf("GL: %s\n", (*ctx)->renderer().c_str());
  for (const std::string& path : stores) {
    auto store = Store::Open(path);
    if (!store.ok()) {
      std::fprintf(stderr, "%s: %s\n", path.c_str(), store.status().ToString().c_str());
      return 1;
    }
    const Layout& layout = (*store)->layout();
    const Vec3 spacing = (*store)->meta().spacing;
    auto model = ErrorModel::Load(**store);
    if (!model.ok()) return 1;
    auto sel = LodSelector::Create(*model, layout, spacing);
    if (!sel.ok()) return 1;
    sel->set_transfer_function(*tf);
    const Vec3 extent{layout.dims().x * spacing.x, layout.dims().y * spacing.y, layout.dims().z * spacing.z};
    const Camera camera = Camera::Orbit(View{30, 15, 1}, extent, 512, 512);
    std::printf("\n%s: %lld nodes, %d levels\n", path.c_str(), static_cast<long long>(sel->node_count()),
                layout.levels());
    std::printf("%-8s %14s %14s %16s %14s\n", "metric", "prioritise ms", "blocks/s", "select(1000) ms",
                "vs paper 19.1k");
    std::vector<float> nu(sel->node_count(), 1.0f);
    for (LodMetric m : {LodMetric::kImage, LodMetric::kMse, LodMetric::kScreen}) {
      sel->set_errors(model->compute(*tf, error_metric_for(m)));
      std::vector<double> imp, tie;
      std::vector<uint8_t> inside;
      std::vector<double> tp, ts;
      for (int k = 0; k < repeat; ++k) {
        auto t0 = Clock::now();
        sel->prioritise(camera, m, nu.data(), &imp, &tie, &inside);
        tp.push_back(seconds_since(t0));
        t0 = Clock::now();
        const LodCut cut = sel->select(camera, m, nu.data(), 1000);
        ts.push_back(seconds_since(t0));
      }
      const double p = median(tp);
      const double rate = sel->node_count() / p;
      std::printf("%-8s %14.3f %14.3g %16.3f %13.0fx\n", lod_metric_name(m), p * 1e3, rate, median(ts) * 1e3,
                  rate / 19.1e3);
    }

    // Visibility: every node of the tree, the default level.
    const int level = default_visibility_level(layout);
    auto source = make_local_block_source(**store, size_t{256} << 20);
    auto lease = source->acquire(layout.level_nodes(level));
    if (!lease.ok() || !(*lease)->wait_all(std::chrono::minutes(10)).ok()) return 1;
    auto vol = make_opacity_volume(layout, spacing, level, (*lease)->ready(), *tf);
    if (!vol.ok()) return 1;
    std::vector<VisibilityBox> boxes(sel->node_count());
    for (int64_t i = 0; i < sel->node_count(); ++i) sel->physical_box(i, &boxes[i].lo, &boxes[i].hi);
    auto gpu = GpuVisibility::Create(**ctx);
    if (!gpu.ok()) {
      std::fprintf(stderr, "%s\n", gpu.status().ToString().c_str());
      return 1;
    }
    (void)(*gpu)->set_volume(*vol);
    VisibilityOptions o;
    o.front_fraction = front;
    o.max_resolution = 0;  // the full resolution; `tiled` below is the default
    const VisibilityPlan plan0 = make_visibility_plan(Camera::Orbit(View{30, 15, 1}, extent, 256, 256), *vol, boxes, o);
    std::printf("visibility: level %d (%lldx%lldx%lld), %d slices in %d groups, %zu blocks, front %.2f\n",
                level, static_cast<long long>(vol->dims.x), static_cast<long long>(vol->dims.y),
                static_cast<long long>(vol->dims.z), plan0.slices, plan0.groups, boxes.size(), front);
    std::printf("%-6s %13s %13s %12s %12s %10s %10s %12s %8s | %9s %9s %9s %11s %11s %9s\n", "size", "GPU scan ms",
                "GPU 2log2n ms", "SAT scan ms", "SAT dbl ms", "CPU ms", "CPU/GPU", "max |dnu|", "min nu", "tiled",
                "GPU ms", "CPU ms", "max |dnu|", "mean |dnu|", "cut diff");
    for (int s : sizes) {
      const Camera vc = Camera::Orbit(View{30, 15, 1}, extent, s, s);
      std::vector<float> g, c;
      double t_ms[2], sat_ms[2];
      for (int mi = 0; mi < 2; ++mi) {
        o.sat = mi == 0 ? SatMethod::kRowScan : SatMethod::kDoubling;
        std::vector<double> tt, st;
        for (int k = 0; k < std::max(3, repeat / 3); ++k) {
          auto t0 = Clock::now();
          g.clear();
          if (!(*gpu)->estimate(vc, *vol, boxes, o, &g).ok()) return 1;
          tt.push_back(seconds_since(t0));
          VisibilityTimings vt;
          g.clear();
          if (!(*gpu)->estimate(vc, *vol, boxes, o, &g, &vt).ok()) return 1;
          st.push_back(vt.sat_seconds);
        }
        t_ms[mi] = median(tt) * 1e3;
        sat_ms[mi] = median(st) * 1e3;
      }
      CpuVisibility cpu;
      auto t0 = Clock::now();
      cpu.estimate(vc, *vol, boxes, o, &c);
      const double cpu_ms = seconds_since(t0) * 1e3;
      double diff = 0, min_nu = 1;
      for (size_t i = 0; i < c.size(); ++i) {
        diff = std::max(diff, static_cast<double>(std::abs(c[i] - g[i])));
        min_nu = std::min(min_nu, static_cast<double>(g[i]));
      }
      // The default estimate: tiles of the view's pixels, against the full one above.
      VisibilityOptions tiled = o;
      tiled.sat = SatMethod::kRowScan;
      tiled.max_resolution = max_resolution;
      const VisibilityPlan tp = make_visibility_plan(vc, *vol, boxes, tiled);
      std::vector<double> tt;
      std::vector<float> tg, tc;
      for (int k = 0; k < repeat; ++k) {
        auto t1 = Clock::now();
        tg.clear();
        if (!(*gpu)->estimate(vc, *vol, boxes, tiled, &tg).ok()) return 1;
        tt.push_back(seconds_since(t1));
      }
      t0 = Clock::now();
      cpu.estimate(vc, *vol, boxes, tiled, &tc);
      const double tiled_cpu_ms = seconds_since(t0) * 1e3;
      double tdiff = 0, tsum = 0;
      for (size_t i = 0; i < g.size(); ++i) {
        const double d = std::abs(static_cast<double>(tg[i]) - g[i]);
        tdiff = std::max(tdiff, d);
        tsum += d;
      }
      // What the change does to the LOD cut (image metric, the same view): blocks in one
      // cut and not in the other, over the cut's size.
      sel->set_errors(model->compute(*tf, error_metric_for(LodMetric::kImage)));
      const int64_t cut_budget = std::min<int64_t>(1000, sel->node_count() / 2);
      const LodCut full_cut = sel->select(vc, LodMetric::kImage, g.data(), cut_budget);
      const LodCut tiled_cut = sel->select(vc, LodMetric::kImage, tg.data(), cut_budget);
      std::vector<NodeId> a = full_cut.nodes, b = tiled_cut.nodes, only;
      std::sort(a.begin(), a.end());
      std::sort(b.begin(), b.end());
      std::set_symmetric_difference(a.begin(), a.end(), b.begin(), b.end(), std::back_inserter(only));
      char cut_diff[32];
      std::snprintf(cut_diff, sizeof cut_diff, "%zu/%zu", only.size(), a.size());
      char tiles[32];
      std::snprintf(tiles, sizeof tiles, "%dx%d", tp.width, tp.height);
      std::printf("%-6d %13.2f %13.2f %12.2f %12.2f %10.1f %9.1fx %12.4f %8.3f | %9s %9.2f %9.1f %9.4f %11.5f %9s\n", s,
                  t_ms[0], t_ms[1], sat_ms[0], sat_ms[1], cpu_ms, cpu_ms / t_ms[0], diff, min_nu, tiles,
                  median(tt) * 1e3, tiled_cpu_ms, tdiff, g.empty() ? 0.0 : tsum / g.size(), cut_diff);
    }
  }
  return 0;
}

}  // namespace
}  // namespace voltree::render

int main(int argc, char** argv) { return voltree::render::run(argc, argv); }
