// Per-frame work against the size of the tree (issue 21), eager and lazy side by side in
// one run, on each store given:
//   TF edit -> new cut    eager: ErrorModel::compute for every node, the importance of every
//                         node, the refinement (the path before issue 21); lazy: the F/D
//                         tables, then the refinement computing the errors it reaches
//                         (storage/lazy_errors.h). Two edits: one control point dragged (the
//                         TF editor), and a switch to another preset.
//   camera move -> new cut   a 6° orbit step, errors known: eager prioritises every node,
//                         lazy evaluates the nodes the refinement reaches.
//   visibility            the estimate over every node's box (the frame pipeline before
//                         issue 21) against the tables kept for ν on demand
//                         (VisibilityField, the pipeline now), each with the selection that
//                         reads ν (GPU on this machine's GL); time, bytes, equal cuts.
//   bytes                 what a viewer's selection holds: the store-backed error model
//                         (ErrorModel::Open: the per-node summary and the table cache) and
//                         the lazy state, against the resident one (ErrorModel::Load: every
//                         node's record and tables) and the eager arrays; the selector; the
//                         visibility's per-node boxes and ν against the field's tables; the
//                         process RSS after each step.
// The lazy side runs on the store-backed model, the eager side on the resident one.
// Every lazy cut is checked equal to the eager one (node list and order).
//
//   voltree_bench_scale --store A.voltree [--store B ...] --tf mri --other ct-bone
//                       [--metric screen --metric image] [--budget 1000] [--repeat 5]
//                       [--record-pass] (the lazy side on the record pass's model, as for a store
//                       without the summary file) [--eager false] (no Load: the lazy side alone)
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "render/camera.h"
#include "render/gl_context.h"
#include "render/lod.h"
#include "render/visibility.h"
#include "storage/block_source.h"
#include "storage/errors.h"
#include "storage/lazy_errors.h"
#include "storage/store.h"
#include "storage/transfer_function.h"

namespace voltree::render {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }
double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : v[v.size() / 2];
}
// A field of /proc/self/status in MiB: VmRSS (everything resident), RssAnon (this process's
// own memory) or RssFile (pages of mapped files: the store, the summary and tables files,
// shared with every other process that maps them).
double status_mib(const std::string& field) {
  std::ifstream f("/proc/self/status");
  std::string key;
  while (f >> key) {
    if (key == field) {
      double kb = 0;
      f >> kb;
      return kb / 1024;
    }
  }
  return 0;
}
double rss_mib() { return status_mib("VmRSS:"); }
double mib(int64_t bytes) { return static_cast<double>(bytes) / (1 << 20); }
template <typename V>
int64_t bytes_of(const V& v) {
  return static_cast<int64_t>(v.capacity() * sizeof(typename V::value_type));
}
int64_t node_errors_bytes(const NodeErrors& e) {
  return bytes_of(e.error) + bytes_of(e.raw_error) + bytes_of(e.emission) + bytes_of(e.histogram_emission) +
         bytes_of(e.histogram_opacity) + bytes_of(e.pair_error) + bytes_of(e.covariance) + bytes_of(e.luminance) +
         bytes_of(e.contrast) + bytes_of(e.tables.d);
}

// `tf` with its middle opacity point moved by a tenth of the domain and raised a little
// (one drag in the TF editor).
TransferFunction dragged(const TransferFunction& tf) {
  std::vector<TransferFunction::OpacityPoint> o = tf.opacity_points();
  const size_t k = o.size() / 2;
  const double w = tf.domain_max() - tf.domain_min();
  o[k].x = std::clamp(o[k].x + 0.1 * w, k > 0 ? o[k - 1].x : tf.domain_min(), k + 1 < o.size() ? o[k + 1].x : tf.domain_max());
  o[k].opacity = std::min(1.0, o[k].opacity + 0.1);
  auto r = TransferFunction::FromPoints(tf.colour_points(), o, tf.colour_space(), tf.name() + "-dragged");
  return r.ok() ? *r : tf;
}

int run(int argc, char** argv) {
  CLI::App app{"Per-frame work against the tree's size: eager vs lazy errors"};
  std::vector<std::string> stores, metrics{"screen", "image"};
  std::string tf_name = "mri", other_name = "ct-bone";
  int64_t budget = 1000;
  int repeat = 5, steps = 8;
  bool visibility = true;
  int64_t cache_mib = 16, cache_max_mib = ErrorModel::DefaultCacheMaxBytes() >> 20;
  bool record_pass = false, eager = true;
  int warm_threads = ErrorModel::PassThreads();
  app.add_option("--store", stores, "store(s)")->required();
  bool ahead = true;
  app.add_option("--ahead", ahead, "an edit may compute its pair errors ahead on the cores (LazyErrors::pairs_ahead)");
  app.add_option("--warm-threads", warm_threads, "threads of the warm-up after the first cut (the viewer's: the cores, up to 8)")
      ->check(CLI::Range(1, 64))
      ->capture_default_str();
  app.add_option("--cache-mib", cache_mib, "the store-backed model's table cache, MiB")->capture_default_str();
  app.add_option("--cache-max-mib", cache_max_mib,
                 "the most it grows to when one TF's tables do not fit, MiB (the product's default; "
                 "--cache-max-mib 16 with --cache-mib 16: the fixed cache of before)")
      ->capture_default_str();
  app.add_option("--tf", tf_name, "transfer function")->capture_default_str();
  app.add_option("--other", other_name, "the preset an edit switches to")->capture_default_str();
  app.add_option("--metric", metrics, "LOD metric presets")->capture_default_str();
  app.add_option("--budget", budget, "blocks")->capture_default_str();
  app.add_option("--repeat", repeat, "TF edits of each kind (median)")->capture_default_str();
  app.add_option("--steps", steps, "camera steps (median)")->capture_default_str();
  app.add_flag("--record-pass", record_pass,
               "the lazy side on the model built by the record pass (as for a store without the summary file)");
  app.add_option("--eager", eager,
                 "also the eager side (Load: every table resident; false for a store too large for it: the lazy "
                 "side alone, its cuts not compared)")
      ->capture_default_str();
  app.add_option("--visibility", visibility, "also time the visibility estimate (GL)")->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  auto tf = TransferFunction::Load(tf_name);
  auto other = TransferFunction::Load(other_name);
  if (!tf.ok() || !other.ok()) {
    std::fprintf(stderr, "bad --tf or --other\n");
    return 1;
  }
  const TfTables base = TfTables::Build(*tf), drag = TfTables::Build(dragged(*tf)), swap = TfTables::Build(*other);

  std::printf("%-14s %8s %-7s | %-28s | %-25s | %-19s | %s\n", "store", "nodes", "metric",
              "TF drag -> cut ms eager/lazy", "preset switch eager/lazy", "camera eager/lazy", "lazy evaluated");
  for (const std::string& path : stores) {
    auto store = Store::Open(path);
    if (!store.ok()) {
      std::fprintf(stderr, "%s: %s\n", path.c_str(), store.status().ToString().c_str());
      return 1;
    }
    const Layout& layout = (*store)->layout();
    const Vec3 sp = (*store)->meta().spacing;
    const Vec3 extent{layout.dims().x * sp.x, layout.dims().y * sp.y, layout.dims().z * sp.z};
    const double rss0 = rss_mib();
    auto t0 = Clock::now();
    auto opened = ErrorModel::Open(**store, {}, cache_mib << 20,
                                   record_pass ? ErrorModel::SummarySource::kRecordPass : ErrorModel::SummarySource::kMapped,
                                   cache_max_mib << 20);
    if (!opened.ok()) return 1;
    const double open_ms = ms_since(t0);
    const double rss_opened = rss_mib();
    // The same model by the pass over every node record (stores without the summary file,
    // and every store before it: main's Open), for the comparison in one run.
    t0 = Clock::now();
    auto by_records = ErrorModel::Open(**store, {}, cache_mib << 20, ErrorModel::SummarySource::kRecordPass);
    if (!by_records.ok()) return 1;
    const double pass_ms = ms_since(t0);
    const int64_t pass_bytes = by_records->memory_bytes();
    by_records = Status::Internal("released");
    const double rss_pass = rss_mib();
    t0 = Clock::now();
    std::optional<Result<ErrorModel>> loaded;
    if (eager) {
      loaded.emplace(ErrorModel::Load(**store));
      if (!loaded->ok()) return 1;
    }
    // Without the eager side, its selector runs on the store-backed model (visibility boxes).
    const ErrorModel* model = eager ? &**loaded : &*opened;
    const double load_ms = eager ? ms_since(t0) : 0;
    const double rss_model = rss_mib();
    auto eager_sel = LodSelector::Create(*model, layout, sp);
    const double rss_sel0 = rss_mib();
    auto lazy_sel = LodSelector::Create(*opened, layout, sp);
    if (!eager_sel.ok() || !lazy_sel.ok()) return 1;
    const double rss_sel = rss_mib();
    const int64_t n = model->node_count();
    std::string name = path.substr(path.find_last_of('/') + 1);
    struct Memory {
      std::string metric;
      int64_t lazy_bytes, eager_bytes;
      int64_t evaluated;
      double bounds_ms, first_cut_ms, warm_ms;
    };
    std::vector<Memory> memory;
    for (const std::string& mname : metrics) {
      auto m = parse_lod_metric(mname);
      if (!m) return 1;
      const LodReading reading = reading_preset(*m);
      const ErrorMetric em = error_metric_for(reading);
      NodeErrors eager_errors;
      std::vector<double> imp, tie;
      LazyErrors lazy(*opened);
      lazy.set_pairs_ahead_allowed(ahead);
      // As the viewer's job: the TF first, so that the metric's first pass (the bounds: one
      // pass over the store's tables) computes its pair errors too.
      lazy.set_transfer_function(base);
      t0 = Clock::now();
      lazy.set_metric(em);
      const double bounds_ms = ms_since(t0);
      lazy_sel->set_lazy_errors(&lazy);
      bool same = true;
      auto eager_cut = [&](const Camera& camera) {
        if (!eager) return LodCut{};
        eager_sel->prioritise(camera, reading, nullptr, &imp, &tie);
        return eager_sel->select_by(camera, imp, tie, budget);
      };
      auto eager_tf = [&](const TfTables& t, const Camera& camera) {
        if (!eager) return LodCut{};
        model->compute(t, em, &eager_errors);
        eager_sel->set_transfer_function(t);
        eager_sel->set_errors(eager_errors);
        return eager_cut(camera);
      };
      auto lazy_tf = [&](const TfTables& t, const Camera& camera) {
        lazy.set_transfer_function(t);
        lazy_sel->set_transfer_function(t);
        return lazy_sel->select(camera, reading, nullptr, budget);
      };
      const Camera camera0 = Camera::Orbit(View{30, 15, 1}, extent, 512, 512);
      // Warm: the first TF for both. The lazy side's first cut (on the first pass's pair
      // errors), then the tables that pass spared read into the cache, as the viewer does
      // behind its frames (FramePipeline::warming_tables).
      eager_tf(base, camera0);
      t0 = Clock::now();
      lazy_tf(base, camera0);
      const double first_cut_ms = ms_since(t0);
      t0 = Clock::now();
      opened->read_tables_into_cache(lazy.tables_the_pass_spared(), nullptr, warm_threads);
      const double warm_ms = ms_since(t0);
      std::vector<double> drag_e, drag_l, swap_e, swap_l, cam_e, cam_l;
      int64_t evaluated_drag = 0, evaluated_swap = 0, evaluated_cam = 0, ahead_max = 0;
      for (int r = 0; r < repeat; ++r) {
        for (int kind = 0; kind < 2; ++kind) {
          const TfTables& t = kind == 0 ? drag : swap;
          // Edit and back: both directions are edits.
          for (const TfTables* step : {&t, &base}) {
            t0 = Clock::now();
            const LodCut a = eager_tf(*step, camera0);
            (kind == 0 ? drag_e : swap_e).push_back(ms_since(t0));
            t0 = Clock::now();
            const LodCut b = lazy_tf(*step, camera0);
            (kind == 0 ? drag_l : swap_l).push_back(ms_since(t0));
            same = same && (!eager || a.nodes == b.nodes);
            (kind == 0 ? evaluated_drag : evaluated_swap) = std::max(kind == 0 ? evaluated_drag : evaluated_swap, lazy.nodes_evaluated());
            ahead_max = std::max(ahead_max, lazy.pairs_ahead());
          }
        }
      }
      lazy_tf(base, camera0);
      eager_tf(base, camera0);
      const int64_t before = lazy.nodes_evaluated();
      for (int s = 1; s <= steps; ++s) {
        const Camera camera = Camera::Orbit(View{30.0 + 6 * s, 15, 1}, extent, 512, 512);
        t0 = Clock::now();
        const LodCut a = eager_cut(camera);
        cam_e.push_back(ms_since(t0));
        t0 = Clock::now();
        const LodCut b = lazy_sel->select(camera, reading, nullptr, budget);
        cam_l.push_back(ms_since(t0));
        same = same && (!eager || a.nodes == b.nodes);
      }
      evaluated_cam = lazy.nodes_evaluated() - before;
      char drag_cell[64], swap_cell[64], cam_cell[64], eval_cell[160];
      std::snprintf(drag_cell, sizeof drag_cell, "%8.1f / %7.2f (%5.1fx)", median(drag_e), median(drag_l),
                    median(drag_e) / std::max(1e-3, median(drag_l)));
      std::snprintf(swap_cell, sizeof swap_cell, "%7.1f / %7.2f (%5.1fx)", median(swap_e), median(swap_l),
                    median(swap_e) / std::max(1e-3, median(swap_l)));
      std::snprintf(cam_cell, sizeof cam_cell, "%6.1f / %5.2f (%4.0fx)", median(cam_e), median(cam_l),
                    median(cam_e) / std::max(1e-3, median(cam_l)));
      std::snprintf(eval_cell, sizeof eval_cell,
                    "drag %lld, switch %lld, camera %lld of %lld inner; pairs ahead %lld; cuts %s",
                    static_cast<long long>(evaluated_drag), static_cast<long long>(evaluated_swap),
                    static_cast<long long>(evaluated_cam),
                    static_cast<long long>(n - layout.grid(layout.leaf_level()).count()),
                    static_cast<long long>(ahead_max),
                    !eager ? "not compared" : same ? "equal" : "DIFFER");
      std::printf("%-14s %8lld %-7s | %-28s | %-25s | %-19s | %s\n", name.c_str(), static_cast<long long>(n),
                  mname.c_str(), drag_cell, swap_cell, cam_cell, eval_cell);
      std::fflush(stdout);
      memory.push_back({mname, lazy.memory_bytes(), node_errors_bytes(eager_errors), lazy.nodes_evaluated(), bounds_ms,
                        first_cut_ms, warm_ms});
      if (!same) return 1;
    }
    // Visibility: the estimate over every node's box (the frame pipeline before issue 21:
    // ν per node) against the tables kept for ν on demand (VisibilityField, as the frame
    // pipeline runs it now), each followed by the selection that reads ν; same cuts.
    double vis_ms = -1, field_ms = -1, readback_ms = -1, select_box_ms = -1, select_field_ms = -1, trip_ms = -1;
    int64_t field_bytes = 0, refinements = 0;
    bool vis_same = true;
    if (visibility) {
      auto ctx = GlContext::Create();
      if (ctx.ok()) {
        const int level = default_visibility_level(layout);
        auto source = make_local_block_source(**store, size_t{256} << 20);
        auto lease = source->acquire(layout.level_nodes(level));
        if (lease.ok() && (*lease)->wait_all(std::chrono::minutes(10)).ok()) {
          auto vol = make_opacity_volume(layout, sp, level, (*lease)->ready(), base);
          auto gpu = GpuVisibility::Create(**ctx);
          if (vol.ok() && gpu.ok() && (*gpu)->set_volume(*vol).ok()) {
            LazyErrors errors(*opened);
            errors.set_metric(ErrorMetric::kMse);
            errors.set_transfer_function(base);
            lazy_sel->set_transfer_function(base);
            lazy_sel->set_lazy_errors(&errors);
            const LodReading reading = reading_preset(LodMetric::kScreen);
            std::vector<double> tv, tf_, trb, tsb, tsf;
            std::vector<float> nu;
            VisibilityField field;
            // Every node's box, as the pipeline held them (built once per store).
            std::vector<VisibilityBox> boxes(n);
            for (int64_t i = 0; i < n; ++i) eager_sel->physical_box(i, &boxes[i].lo, &boxes[i].hi);
            for (int k = 0; k < 3; ++k) {
              const Camera vc = Camera::Orbit(View{30.0 + 6 * k, 15, 1}, extent, 512, 512);
              t0 = Clock::now();
              nu.clear();
              if (!(*gpu)->estimate(vc, *vol, boxes, VisibilityOptions{}, &nu).ok()) break;
              tv.push_back(ms_since(t0));
              // Untimed first: the errors of the nodes this view reaches, computed once
              // (LazyErrors keeps them), so that both timed selections below find them.
              (void)lazy_sel->select(vc, reading, nu.data(), budget);
              t0 = Clock::now();
              const LodCut a = lazy_sel->select(vc, reading, nu.data(), budget);
              tsb.push_back(ms_since(t0));
              t0 = Clock::now();
              field.clear();
              VisibilityTimings vt;
              if (!(*gpu)->estimate(vc, *vol, VisibilityOptions{}, &field).ok()) break;
              tf_.push_back(ms_since(t0));
              // The read-back alone, timed apart (the timings' glFinish would slow the rest).
              VisibilityField timed;
              if (!(*gpu)->estimate(vc, *vol, VisibilityOptions{}, &timed, &vt).ok()) break;
              trb.push_back(vt.readback_seconds * 1e3);
              t0 = Clock::now();
              const LodCut b = lazy_sel->select(vc, reading, field, budget);
              tsf.push_back(ms_since(t0));
              vis_same = vis_same && a.nodes == b.nodes;
              refinements = b.refinements;
            }
            vis_ms = median(tv);
            field_ms = median(tf_);
            readback_ms = median(trb);
            select_box_ms = median(tsb);
            select_field_ms = median(tsf);
            field_bytes = field.memory_bytes();
            // The other way to keep the tables on the GPU: ν evaluated there in batches,
            // one round trip (a dispatch and a small read-back) per refinement step at the
            // least, since the refinement needs a node's ν before it goes on.
            std::vector<double> trips;
            for (int k = 0; k < 20; ++k) {
              t0 = Clock::now();
              if (!(*gpu)->sat_of({1u}, 1, 1, SatMethod::kRowScan).ok()) break;
              trips.push_back(ms_since(t0));
            }
            trip_ms = median(trips);
            lazy_sel->set_lazy_errors(nullptr);
          }
        }
      }
    }
    const ErrorModel::CacheStats cs = opened->cache_stats();
    std::printf("%-14s   store-backed model (Open, summary %s): %.1f ms, RSS +%.0f MiB, memory_bytes %.1f MiB (%lld "
                "records and %lld tables read, cache %.1f of %.1f MiB); by the record pass: %.0f ms, memory_bytes %.1f MiB; "
                "resident (Load): %.0f ms, RSS +%.0f MiB, memory_bytes %.1f MiB; "
                "selector RSS +%.1f MiB each\n",
                name.c_str(), opened->summary_mapped() ? "mapped" : "built by the record pass", open_ms,
                rss_opened - rss0, mib(opened->memory_bytes()),
                static_cast<long long>(cs.record_reads), static_cast<long long>(cs.table_reads), mib(cs.cached_bytes),
                mib(cs.limit_bytes), pass_ms, mib(pass_bytes), load_ms, rss_model - rss_pass, mib(model->memory_bytes()),
                (rss_sel - rss_sel0));
    // Per box: the boxes and ν (host), the GPU's rectangles (32 bytes) and ν (4 bytes).
    const int64_t box_bytes = n * static_cast<int64_t>(sizeof(VisibilityBox) + sizeof(float) + 32 + 4);
    std::printf("%-14s   visibility, per box (before): estimate over all %lld boxes %.1f ms, then select %.2f ms; "
                "%.1f MiB (boxes, nu, GPU rects and nu)\n",
                name.c_str(), static_cast<long long>(n), vis_ms, select_box_ms, mib(box_bytes));
    std::printf("%-14s   visibility, on demand (after): tables %.1f ms (read back %.2f ms), then select with nu "
                "on demand %.2f ms; %.1f KiB of tables (and as much on the GPU); cuts %s; a GPU round trip %.3f ms "
                "x %lld refinements if nu were evaluated on the GPU\n",
                name.c_str(), field_ms, readback_ms, select_field_ms, static_cast<double>(field_bytes) / 1024,
                vis_same ? "equal" : "DIFFER", trip_ms, static_cast<long long>(refinements));
    if (!vis_same) return 1;
    for (const Memory& m : memory)
      std::printf("%-14s   %-7s lazy state %.2f MiB (%lld nodes computed; bounds built in %.0f ms, then the first cut "
                  "%.0f ms, the spared tables read into the cache %.0f ms on %d threads) vs eager arrays %.2f MiB; "
                  "a viewer's selection: %.1f MiB lazy vs %.1f MiB eager\n",
                  name.c_str(), m.metric.c_str(), mib(m.lazy_bytes), static_cast<long long>(m.evaluated), m.bounds_ms,
                  m.first_cut_ms, m.warm_ms, warm_threads,
                  mib(m.eager_bytes), mib(opened->memory_bytes() + m.lazy_bytes),
                  mib(model->memory_bytes() + m.eager_bytes));
    std::printf("%-14s   RSS at the end %.0f MiB: own (RssAnon) %.0f MiB, mapped files (RssFile, shared) %.0f MiB; "
                "tables file %s\n",
                name.c_str(), rss_mib(), status_mib("RssAnon:"), status_mib("RssFile:"),
                opened->tables_mapped() ? "mapped" : "none");
  }
  return 0;
}

}  // namespace
}  // namespace voltree::render

int main(int argc, char** argv) { return voltree::render::run(argc, argv); }
