// Lazy errors (storage/lazy_errors.h, issue 21): every node's error, asked in any order, is
// bit for bit the eager pass's (ErrorModel::compute), and the cuts selected from them are
// the eager cuts, node for node and in the same order, on every store and transfer
// function the suite uses, for every error reading and every preset; and the selection
// evaluates only the nodes it reaches.
#include <gtest/gtest.h>
#include <xxhash.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <numeric>
#include <random>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "render/camera.h"
#include "render/lod.h"
#include "render_test_util.h"
#include "storage/errors.h"
#include "storage/lazy_errors.h"
#include "storage/node_summary.h"
#include "storage/store.h"
#include "storage/tables_file.h"

namespace voltree {

// ErrorModel's pass over every node's view, private to it and LazyErrors.
struct ErrorModelPassTest {
  template <typename Fn>
  static Status for_each_view(const ErrorModel& m, Fn fn, std::function<bool(int64_t)> skip = nullptr,
                              int threads = 1) {
    return m.for_each_view(true, fn, skip, threads);
  }
};

namespace render {
namespace {

using testing::run_voltree;

struct Case {
  std::string name;
  std::unique_ptr<Store> store;
  std::unique_ptr<ErrorModel> model;   // resident (Load): the eager pass's
  std::unique_ptr<ErrorModel> opened;  // store-backed (Open), a cache of 64 KiB that does not grow: evicts
};

// The stores of the suite: the CT at 32³ (the shared fixture) and 16³ blocks, the MRI, the
// stores of earlier formats in tests/data (their subtree ranges bounded at load), and
// procedural volumes imported from synth: specs (u8 plateaus; dense u16 noise).
std::vector<Case>& cases() {
  static testing::TempDir dir;
  static std::vector<Case> all = [] {
    std::vector<std::pair<std::string, std::string>> paths;
    paths.push_back({"ct32", testing::ct_store()});
    const std::string src = VOLTREE_SOURCE_DIR;
    auto import = [&](const std::string& name, const std::string& args) {
      const std::string out = dir.path + "/" + name + ".voltree";
      auto r = run_voltree("import " + args + " -q -o " + out);
      EXPECT_EQ(r.code, 0) << name << ": " << r.err;
      if (r.code == 0) paths.push_back({name, out});
    };
    import("ct16", src + "/data/samples/cranium.raw --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5 --block 16");
    import("mri", src + "/data/samples/ch2.nii.gz --block 16");
    import("rm", "synth:rm:96x80x64 --block 16");
    import("noise-u16", "synth:noise:48x48x40 --type u16 --block 8");
    paths.push_back({"ct-crop-format2", src + "/tests/data/ct_crop_format2.voltree"});
    paths.push_back({"wide-format3", src + "/tests/data/wide_format3.voltree"});
    std::vector<Case> out;
    for (auto& [name, path] : paths) {
      if (path.empty()) continue;
      auto s = Store::Open(path);
      EXPECT_TRUE(s.ok()) << name << ": " << s.status().ToString();
      if (!s.ok()) continue;
      auto m = ErrorModel::Load(**s);
      EXPECT_TRUE(m.ok()) << name << ": " << m.status().ToString();
      if (!m.ok()) continue;
      auto o = ErrorModel::Open(**s, {}, 64 << 10, ErrorModel::SummarySource::kMapped, 64 << 10);
      EXPECT_TRUE(o.ok()) << name << ": " << o.status().ToString();
      if (!o.ok()) continue;
      out.push_back({name, std::move(*s), std::make_unique<ErrorModel>(std::move(*m)),
                     std::make_unique<ErrorModel>(std::move(*o))});
    }
    return out;
  }();
  return all;
}

std::vector<TfTables> transfer_functions() {
  std::vector<TfTables> out;
  for (const char* name : {"ct-bone", "ct-skin-bone", "mri"}) {
    auto tf = TransferFunction::Load(name);
    EXPECT_TRUE(tf.ok()) << name;
    if (tf.ok()) out.push_back(TfTables::Build(*tf));
  }
  return out;
}

const ErrorMetric kMetrics[] = {ErrorMetric::kImage, ErrorMetric::kMse, ErrorMetric::kSnrmse,
                                ErrorMetric::kImageCd, ErrorMetric::kImageDe};

TEST(LazyErrors, EveryNodeEqualsTheEagerPassBitForBitInAnyOrder) {
  ASSERT_GE(cases().size(), 6u);
  const std::vector<TfTables> tfs = transfer_functions();
  for (Case& c : cases())
   for (const ErrorModel* model : {c.model.get(), c.opened.get()}) {
    const std::string kind = model->resident() ? " resident" : " store-backed";
    ASSERT_EQ(model->node_count(), c.model->node_count());
    LazyErrors lazy(*model);
    const int64_t n = c.model->node_count();
    std::vector<int64_t> order(n);
    std::iota(order.begin(), order.end(), 0);
    std::mt19937 rng(7);
    for (size_t t = 0; t < tfs.size(); ++t) {
      for (ErrorMetric metric : kMetrics) {
        SCOPED_TRACE(c.name + kind + " tf " + std::to_string(t) + " " + error_metric_name(metric));
        const NodeErrors eager = c.model->compute(tfs[t], metric);
        lazy.set_metric(metric);
        lazy.set_transfer_function(tfs[t]);
        // Leaves first in a shuffled order, so that branch and bound meets nodes whose
        // subtrees are partly known.
        std::shuffle(order.begin(), order.end(), rng);
        int64_t wrong = 0;
        for (int64_t i : order) {
          if (lazy.error(i) != eager.error[i] || lazy.raw_error(i) != eager.raw_error[i]) ++wrong;
          if (lazy.emission(i) != eager.emission[i] || lazy.histogram_emission(i) != eager.histogram_emission[i] ||
              lazy.histogram_opacity(i) != eager.histogram_opacity[i])
            ++wrong;
        }
        EXPECT_EQ(wrong, 0);
        EXPECT_EQ(lazy.normaliser(), eager.normaliser);
        EXPECT_TRUE(model->status().ok()) << model->status().ToString();
      }
    }
  }
}

// The bounds' pass (LazyErrors::build_bounds) reads every table on several threads and
// skips the nodes whose parent's quantised subtree range is one level. Both rest on facts
// checked here on every store of the suite: a threaded pass sees each node it does not skip
// once, with the views a one-thread pass sees; and a skipped node's table is all (L, L)
// cells with the parent's and its own mean level L, so its row of the bounds is exactly 0.
TEST(LazyErrors, TheBoundsPassOnThreadsSeesEveryTableOnceAndSkipsOnlyOneLevelFamilies) {
  ASSERT_GE(cases().size(), 6u);
  int64_t skipped_total = 0;
  for (Case& c : cases()) {
    SCOPED_TRACE(c.name);
    const ErrorModel& m = *c.opened;
    const int64_t n = m.node_count();
    auto one_level_parent = [&m](int64_t j) {
      const int64_t p = m.parent_index(j);
      return p >= 0 && m.summary(p).range_lo == m.summary(p).range_hi;
    };
    // What a view holds: its voxels and a hash of its cells.
    auto digest = [](const auto& v) {
      uint64_t h = v.valid_voxels * 0x9E3779B97F4A7C15ull;
      for (auto e = v.entries; e != v.entries_end; ++e)
        h = (h ^ (uint64_t{e->parent} << 32 | uint64_t{e->child} << 16 | e->count)) * 0x100000001B3ull;
      return h;
    };
    std::vector<uint64_t> want(n, 0);
    std::vector<int> seen_once(n, 0);
    int64_t skipped = 0, nonzero_in_skipped = 0;
    ASSERT_TRUE(ErrorModelPassTest::for_each_view(m, [&](int64_t j, const auto& v) -> Status {
                  want[j] = digest(v);
                  ++seen_once[j];
                  if (one_level_parent(j)) {
                    ++skipped;
                    const int64_t p = m.parent_index(j);
                    const int level = m.summary(p).range_lo;
                    if (m.mean_level(p) != level || m.mean_level(j) != level) ++nonzero_in_skipped;
                    for (auto e = v.entries; e != v.entries_end; ++e)
                      if (e->parent != level || e->child != level) ++nonzero_in_skipped;
                  }
                  return Status::Ok();
                }).ok());
    EXPECT_EQ(std::count(seen_once.begin(), seen_once.end(), 1), n);
    EXPECT_EQ(nonzero_in_skipped, 0);
    skipped_total += skipped;
    for (int threads : {2, 4}) {
      std::vector<uint64_t> got(n, 0);
      std::vector<std::atomic<int>> calls(n);
      ASSERT_TRUE(ErrorModelPassTest::for_each_view(m, [&](int64_t j, const auto& v) -> Status {
                    got[j] = digest(v);
                    calls[j].fetch_add(1);
                    return Status::Ok();
                  }, one_level_parent, threads).ok());
      int64_t wrong = 0;
      for (int64_t j = 0; j < n; ++j) {
        const int expect = one_level_parent(j) ? 0 : 1;
        if (calls[j].load() != expect || (expect && got[j] != want[j])) ++wrong;
      }
      EXPECT_EQ(wrong, 0) << threads << " threads";
    }
    // A failure stops the pass and is returned, whichever thread met it.
    const Status st = ErrorModelPassTest::for_each_view(m, [&](int64_t j, const auto&) -> Status {
      return j == n / 2 ? Status::Corruption("node " + std::to_string(j)) : Status::Ok();
    }, nullptr, 3);
    EXPECT_TRUE(st.IsCorruption()) << st.ToString();
    // So does an exception on a worker thread (an allocation that fails): a status, not the
    // end of the process.
    const Status thrown = ErrorModelPassTest::for_each_view(m, [&](int64_t j, const auto&) -> Status {
      if (j == n - 1) throw std::runtime_error("no memory for node " + std::to_string(j));
      return Status::Ok();
    }, nullptr, 3);
    EXPECT_FALSE(thrown.ok());
    EXPECT_NE(thrown.ToString().find("no memory for node"), std::string::npos) << thrown.ToString();
  }
  // The rm volume's plateaus: the skip is exercised, not vacuous.
  EXPECT_GT(skipped_total, 0);
}

// With the TF set before an image error's first use, the bounds' pass (every table once,
// not cached) computes that TF's pair errors too: evaluating every node then reads only the
// tables the pass skipped, and equals the eager pass bit for bit. The tables it spared are
// all the other children of the evaluated nodes; read into the cache, they are what the next
// TF's evaluation finds there. That TF drops the pass's pair errors (and equals eager too).
TEST(LazyErrors, TheFirstUsesPassComputesItsTfsPairErrorsAndTheTablesItSparedCanBeCached) {
  ASSERT_GE(cases().size(), 6u);
  const std::vector<TfTables> tfs = transfer_functions();
  ASSERT_GE(tfs.size(), 2u);
  int64_t from_pass_total = 0, dropped_total = 0;
  for (Case& c : cases())
    for (ErrorMetric metric : {ErrorMetric::kImage, ErrorMetric::kImageCd, ErrorMetric::kImageDe}) {
      SCOPED_TRACE(c.name + " " + error_metric_name(metric));
      auto model = ErrorModel::Open(*c.store, {}, 64 << 10, ErrorModel::SummarySource::kMapped, int64_t{256} << 20);
      ASSERT_TRUE(model.ok()) << model.status().ToString();
      const int64_t n = model->node_count();
      auto one_level_parent = [&](int64_t j) {
        const int64_t p = model->parent_index(j);
        return p >= 0 && model->summary(p).range_lo == model->summary(p).range_hi;
      };
      int64_t skipped = 0;
      for (int64_t j = 1; j < n; ++j) skipped += one_level_parent(j) ? 1 : 0;
      LazyErrors lazy(*model);
      lazy.set_transfer_function(tfs[0]);
      lazy.set_metric(metric);
      EXPECT_EQ(model->cache_stats().table_reads, 0);
      const NodeErrors eager = c.model->compute(tfs[0], metric);
      int64_t wrong = 0;
      for (int64_t i = n - 1; i >= 0; --i)
        if (lazy.raw_error(i) != eager.raw_error[i] || lazy.error(i) != eager.error[i]) ++wrong;
      EXPECT_EQ(wrong, 0);
      // Every inner node evaluated: each non-root node's pair error summed once, from the
      // pass unless the pass skipped its table.
      EXPECT_EQ(lazy.pairs_computed(), skipped);
      EXPECT_EQ(model->cache_stats().table_reads, skipped);
      const std::vector<int32_t> spared = lazy.tables_the_pass_spared();
      EXPECT_EQ(static_cast<int64_t>(spared.size()), n - 1 - skipped);
      EXPECT_TRUE(std::is_sorted(spared.begin(), spared.end()));
      from_pass_total += static_cast<int64_t>(spared.size());
      // On two threads (a viewer's warm-up): every spared table read once.
      model->read_tables_into_cache(spared, nullptr, 2);
      const int64_t reads = model->cache_stats().table_reads;
      EXPECT_EQ(reads, n - 1);
      // The next TF: its evaluation reads every pair's table, all of them cached now. Where
      // it gives these levels other colours the pass's pair errors are dropped; where it
      // does not (a store whose values both TFs draw alike) every error stands.
      lazy.set_transfer_function(tfs[1]);
      const std::vector<int32_t> after = lazy.tables_the_pass_spared();
      if (after.empty())
        ++dropped_total;
      else
        EXPECT_EQ(after, spared);
      const NodeErrors next = c.model->compute(tfs[1], metric);
      wrong = 0;
      for (int64_t i = n - 1; i >= 0; --i)
        if (lazy.raw_error(i) != next.raw_error[i] || lazy.error(i) != next.error[i]) ++wrong;
      EXPECT_EQ(wrong, 0);
      EXPECT_EQ(model->cache_stats().table_reads, reads);
      EXPECT_TRUE(model->status().ok()) << model->status().ToString();
      // A cancelled read stops before the first table.
      auto cold = ErrorModel::Open(*c.store, {}, 64 << 10, ErrorModel::SummarySource::kMapped, int64_t{256} << 20);
      ASSERT_TRUE(cold.ok());
      const std::atomic<bool> stop{true};
      cold->read_tables_into_cache(spared, &stop);
      EXPECT_EQ(cold->cache_stats().table_reads, 0);
      cold->read_tables_into_cache(spared, &stop, 2);
      EXPECT_EQ(cold->cache_stats().table_reads, 0);
    }
  EXPECT_GT(from_pass_total, 0);
  EXPECT_GT(dropped_total, 0);
}

// The bounds' pass reports its progress (voltree render draws it): counts that never go
// back, about every 4096 nodes, ending at (n, n); on threads one report at a time; nothing
// for the data-space errors, which have no such pass.
TEST(LazyErrors, TheBoundsPassReportsItsProgressToTheEnd) {
  // 37,449 nodes (8³ blocks of 256³): several reports, on the pass's threads.
  testing::TempDir dir;
  const std::string path = dir.path + "/rm8.voltree";
  auto made = run_voltree("import synth:rm:256x256x256 --block 8 -q -o " + path);
  ASSERT_EQ(made.code, 0) << made.err;
  auto store = Store::Open(path);
  ASSERT_TRUE(store.ok()) << store.status().ToString();
  const std::vector<TfTables> tfs = transfer_functions();
  for (ErrorMetric metric : {ErrorMetric::kImage, ErrorMetric::kMse}) {
    SCOPED_TRACE(error_metric_name(metric));
    auto model = ErrorModel::Open(**store, {}, 64 << 10, ErrorModel::SummarySource::kMapped, 64 << 10);
    ASSERT_TRUE(model.ok());
    const int64_t n = model->node_count();
    std::mutex mu;
    int inside = 0, most_inside = 0;
    std::vector<std::pair<int64_t, int64_t>> reports;
    LazyErrors lazy(*model);
    lazy.set_transfer_function(tfs[0]);
    lazy.set_pass_progress([&](int64_t done, int64_t total) {
      {
        std::lock_guard<std::mutex> l(mu);
        most_inside = std::max(most_inside, ++inside);
      }
      std::this_thread::sleep_for(std::chrono::microseconds(200));  // a bar being drawn
      std::lock_guard<std::mutex> l(mu);
      --inside;
      reports.emplace_back(done, total);
    });
    lazy.set_metric(metric);
    if (!is_image_metric(metric)) {
      EXPECT_TRUE(reports.empty());
      continue;
    }
    ASSERT_FALSE(reports.empty());
    EXPECT_EQ(reports.back(), std::make_pair(n, n));
    EXPECT_EQ(most_inside, 1);
    int64_t last = 0, wrong = 0;
    for (auto [done, total] : reports) {
      if (total != n || done < last || done > n) ++wrong;
      last = done;
    }
    EXPECT_EQ(wrong, 0);
    EXPECT_GT(n, 30000);
    EXPECT_GE(static_cast<int64_t>(reports.size()), 1 + n / 4096 / 2) << "about every 4096 nodes";
  }
}

// The readings of `--metric` and of the `--error` flag over the other factors.
std::vector<LodReading> readings() {
  std::vector<LodReading> out;
  for (LodMetric m : {LodMetric::kImage, LodMetric::kMse, LodMetric::kSnrmse, LodMetric::kScreen,
                      LodMetric::kImageHistogram, LodMetric::kMsePaper, LodMetric::kSnrmsePaper})
    out.push_back(reading_preset(m));
  for (ErrorMetric e : {ErrorMetric::kImageCd, ErrorMetric::kImageDe}) {
    LodReading r = reading_preset(LodMetric::kScreen);
    r.error = e;
    out.push_back(r);
    r.thickness = LodThickness::kOpacity;
    r.emission = LodEmission::kHistogram;
    out.push_back(r);
  }
  return out;
}

TEST(LazyErrors, CutsEqualTheEagerCutsNodeForNode) {
  const std::vector<TfTables> tfs = transfer_functions();
  int64_t compared = 0;
  for (Case& c : cases()) {
    const Layout& layout = c.store->layout();
    const Vec3 sp = c.store->meta().spacing;
    const Dims3 d = layout.dims();
    const Vec3 extent{d.x * sp.x, d.y * sp.y, d.z * sp.z};
    // The lazy side on the store-backed model, as a viewer opens it.
    auto eager = LodSelector::Create(*c.model, layout, sp);
    auto lazy = LodSelector::Create(*c.opened, layout, sp);
    ASSERT_TRUE(eager.ok() && lazy.ok());
    std::vector<std::unique_ptr<LazyErrors>> lazy_errors(kErrorMetricCount);
    // A visibility that varies from node to node, as an estimate gives.
    std::vector<float> nu(c.model->node_count());
    for (size_t i = 0; i < nu.size(); ++i) nu[i] = 0.2f + 0.8f * static_cast<float>((i * 37) % 101) / 100.0f;
    for (size_t t = 0; t < tfs.size(); ++t) {
      eager->set_transfer_function(tfs[t]);
      lazy->set_transfer_function(tfs[t]);
      for (const LodReading& reading : readings()) {
        const ErrorMetric metric = error_metric_for(reading);
        std::unique_ptr<LazyErrors>& le = lazy_errors[static_cast<int>(metric)];
        if (!le) {
          le = std::make_unique<LazyErrors>(*c.opened);
          le->set_metric(metric);
        }
        le->set_transfer_function(tfs[t]);
        eager->set_errors(c.model->compute(tfs[t], metric));
        lazy->set_lazy_errors(le.get());
        for (const View& view : {View{30, 15, 1}, View{200, -40, 2.5}}) {
          const Camera camera = Camera::Orbit(view, extent, 120, 90);
          for (int64_t budget : {int64_t{1}, int64_t{9}, int64_t{40}, int64_t{150}, int64_t{0}}) {
            for (const float* v : {static_cast<const float*>(nullptr), static_cast<const float*>(nu.data())}) {
              SCOPED_TRACE(c.name + " tf " + std::to_string(t) + " " + reading_label(reading) + " budget " +
                           std::to_string(budget) + (v ? " nu" : ""));
              const LodCut a = eager->select(camera, reading, v, budget);
              const LodCut b = lazy->select(camera, reading, v, budget);
              ASSERT_EQ(a.nodes, b.nodes);
              EXPECT_EQ(a.refinements, b.refinements);
              EXPECT_EQ(a.skipped_empty, b.skipped_empty);
              EXPECT_EQ(a.skipped_outside, b.skipped_outside);
              ++compared;
            }
          }
        }
      }
    }
  }
  EXPECT_GT(compared, 1000);
}

// The CT at 16³ blocks, ct-bone and the view the two tests below select for.
struct Ct16View {
  Case* ct16 = nullptr;
  TfTables tables;
  Camera camera;
};
Ct16View ct16_view() {
  Ct16View v;
  for (Case& c : cases())
    if (c.name == "ct16") v.ct16 = &c;
  auto tf = TransferFunction::Load("ct-bone");
  EXPECT_TRUE(tf.ok());
  if (v.ct16 == nullptr || !tf.ok()) return Ct16View{};
  v.tables = TfTables::Build(*tf);
  const Vec3 sp = v.ct16->store->meta().spacing;
  const Dims3 d = v.ct16->store->layout().dims();
  v.camera = Camera::Orbit(View{30, 15, 1}, {d.x * sp.x, d.y * sp.y, d.z * sp.z}, 120, 90);
  return v;
}

// The cache grows while one pass's tables do not fit (ErrorModel::Open): TF edits that
// come back re-read no table, where a cache that does not grow re-reads them on every edit
// (LRU over a cyclic working set larger than it); the cuts are the eager ones either way,
// and the cache never passes its cap.
TEST(LazyErrors, ATableCacheTooSmallForOnePassGrowsToItUpToItsCap) {
  const Ct16View view = ct16_view();
  Case* ct16 = view.ct16;
  ASSERT_NE(ct16, nullptr);
  auto other_tf = TransferFunction::Load("ct-skin-bone");
  ASSERT_TRUE(other_tf.ok());
  const TfTables other = TfTables::Build(*other_tf);
  const Layout& layout = ct16->store->layout();
  const Vec3 sp = ct16->store->meta().spacing;
  const LodReading reading = reading_preset(LodMetric::kImage);
  auto eager_sel = LodSelector::Create(*ct16->model, layout, sp);
  ASSERT_TRUE(eager_sel.ok());
  const int64_t start = 64 << 10, cap = 64 << 20;
  int64_t rereads[2] = {0, 0};
  for (int grows = 0; grows < 2; ++grows) {
    SCOPED_TRACE(grows ? "grows" : "fixed");
    auto model = ErrorModel::Open(*ct16->store, {}, start, ErrorModel::SummarySource::kMapped, grows ? cap : start);
    ASSERT_TRUE(model.ok()) << model.status().ToString();
    auto sel = LodSelector::Create(*model, layout, sp);
    ASSERT_TRUE(sel.ok());
    LazyErrors lazy(*model);
    lazy.set_metric(reading.error);
    sel->set_lazy_errors(&lazy);
    int64_t reads_before_last = 0;
    const TfTables* edits[] = {&view.tables, &other, &view.tables, &other};
    for (int k = 0; k < 4; ++k) {
      if (k == 3) reads_before_last = model->cache_stats().table_reads;
      lazy.set_transfer_function(*edits[k]);
      sel->set_transfer_function(*edits[k]);
      eager_sel->set_transfer_function(*edits[k]);
      eager_sel->set_errors(ct16->model->compute(*edits[k], reading.error));
      EXPECT_EQ(sel->select(view.camera, reading, nullptr, 60).nodes,
                eager_sel->select(view.camera, reading, nullptr, 60).nodes)
          << "edit " << k;
    }
    const ErrorModel::CacheStats st = model->cache_stats();
    rereads[grows] = st.table_reads - reads_before_last;
    EXPECT_LE(st.cached_bytes, grows ? cap : start);
    EXPECT_LE(st.limit_bytes, grows ? cap : start);
    if (grows) {
      EXPECT_GT(st.limit_bytes, start);
    }
    EXPECT_TRUE(model->status().ok());
  }
  // The fourth edit repeats the second: the grown cache holds its tables.
  EXPECT_GT(rereads[0], 0);
  EXPECT_EQ(rereads[1], 0);
  std::printf("tables re-read by a repeated edit: %lld with a fixed 64 KiB cache, %lld grown\n",
              static_cast<long long>(rereads[0]), static_cast<long long>(rereads[1]));
}

// A store-backed model reads from the store only the tables of the nodes the selection
// reaches: a cut of 60 on the CT at 16³ blocks reads nothing for the data-space errors (the
// summary holds their pair errors) and, for an image error, the tables of the pairs its
// errors sum and the histograms of the nodes it weighs; nothing is resident but the summary
// and a cache bounded in bytes.
TEST(LazyErrors, AStoreBackedModelReadsOnlyTheTablesOfTheNodesASelectionReaches) {
  const Ct16View view = ct16_view();
  Case* ct16 = view.ct16;
  ASSERT_NE(ct16, nullptr);
  const TfTables& tables = view.tables;
  const Camera& camera = view.camera;
  const Layout& layout = ct16->store->layout();
  const Vec3 sp = ct16->store->meta().spacing;
  const int64_t n = layout.node_count();
  for (LodMetric preset : {LodMetric::kScreen, LodMetric::kImage}) {
    SCOPED_TRACE(lod_metric_name(preset));
    const LodReading reading = reading_preset(preset);
    const int64_t cache_bytes = 256 << 10;
    auto model = ErrorModel::Open(*ct16->store, {}, cache_bytes, ErrorModel::SummarySource::kMapped, cache_bytes);
    ASSERT_TRUE(model.ok()) << model.status().ToString();
    EXPECT_FALSE(model->resident());
    EXPECT_EQ(model->entry_count(), 0);
    EXPECT_EQ(model->cache_stats().record_reads + model->cache_stats().table_reads, 0);
    auto sel = LodSelector::Create(*model, layout, sp);
    auto eager_sel = LodSelector::Create(*ct16->model, layout, sp);
    ASSERT_TRUE(sel.ok() && eager_sel.ok());
    LazyErrors lazy(*model);
    lazy.set_metric(reading.error);  // the bounds: one pass over the store, not cached
    lazy.set_transfer_function(tables);
    EXPECT_EQ(model->cache_stats().record_reads + model->cache_stats().table_reads, 0);
    sel->set_transfer_function(tables);
    sel->set_lazy_errors(&lazy);
    eager_sel->set_transfer_function(tables);
    eager_sel->set_errors(ct16->model->compute(tables, reading.error));
    const LodCut cut = sel->select(camera, reading, nullptr, 60);
    EXPECT_EQ(cut.nodes, eager_sel->select(camera, reading, nullptr, 60).nodes);
    const ErrorModel::CacheStats st = model->cache_stats();
    const bool image = is_image_metric(reading.error);
    // An image error: each pair summed is one child's tables read (a node read twice only
    // after leaving the cache); it also weighs each node added to the cut by its emission
    // (the root's histogram, the others' already read as children). The data-space errors
    // are the summary's: nothing is read.
    EXPECT_EQ(st.record_reads, 0);
    if (image) {
      EXPECT_GT(st.table_reads, 0);
      EXPECT_LE(st.table_reads, lazy.pairs_computed() + sel->nodes_evaluated());
    } else {
      EXPECT_EQ(st.table_reads, 0);
      EXPECT_GT(lazy.pairs_computed(), 0);
    }
    EXPECT_LE(st.cached_bytes, cache_bytes);
    EXPECT_LT(model->memory_bytes(), ct16->model->memory_bytes() / 4);
    EXPECT_TRUE(model->status().ok());
    std::printf("%s: %lld record and %lld table reads of %lld nodes, %lld pairs summed; model %.2f MiB "
                "(resident %.2f MiB)\n",
                lod_metric_name(preset), static_cast<long long>(st.record_reads),
                static_cast<long long>(st.table_reads), static_cast<long long>(n),
                static_cast<long long>(lazy.pairs_computed()), model->memory_bytes() / 1048576.0,
                ct16->model->memory_bytes() / 1048576.0);
  }
}

// ct-bone with its second opacity point moved by `dx` (an edit in the TF editor: the
// levels between its neighbours change colour, the rest keep theirs).
TransferFunction dragged_ct_bone(double dx) {
  auto tf = TransferFunction::Load("ct-bone");
  EXPECT_TRUE(tf.ok());
  std::vector<TransferFunction::OpacityPoint> opacity = tf->opacity_points();
  EXPECT_GE(opacity.size(), 3u);
  opacity[1].x += dx;
  opacity[1].opacity = std::min(1.0, opacity[1].opacity + 0.1);
  auto edited = TransferFunction::FromPoints(tf->colour_points(), opacity, tf->colour_space(), "dragged");
  EXPECT_TRUE(edited.ok()) << edited.status().ToString();
  return *edited;
}

// The lazy pass computes Eqn 1 only where the refinement and branch and bound need it: on
// the CT at 16³ blocks a cut of 60 evaluates a fraction of the inner nodes for the
// data-space errors (TF-independent, tight bounds) and few more after a TF edit; after
// an edit that moves one control point every cut is still the eager one.
TEST(LazyErrors, ACutAndATfEditEvaluateOnlyWhatTheyReach) {
  const Ct16View view = ct16_view();
  Case* ct16 = view.ct16;
  ASSERT_NE(ct16, nullptr);
  const TfTables& first = view.tables;
  const Camera& camera = view.camera;
  const Layout& layout = ct16->store->layout();
  const Vec3 sp = ct16->store->meta().spacing;
  const int64_t inner = layout.node_count() - layout.grid(layout.leaf_level()).count();
  auto lazy_sel = LodSelector::Create(*ct16->model, layout, sp);
  auto eager_sel = LodSelector::Create(*ct16->model, layout, sp);
  ASSERT_TRUE(lazy_sel.ok() && eager_sel.ok());
  for (ErrorMetric metric : kMetrics) {
    SCOPED_TRACE(error_metric_name(metric));
    LodReading reading = reading_preset(LodMetric::kScreen);
    reading.error = metric;
    LazyErrors lazy(*ct16->model);
    lazy.set_metric(metric);
    lazy.set_transfer_function(first);
    lazy_sel->set_transfer_function(first);
    lazy_sel->set_lazy_errors(&lazy);
    const LodCut cut = lazy_sel->select(camera, reading, nullptr, 60);
    EXPECT_LE(cut.nodes.size(), 60u);
    EXPECT_LT(lazy_sel->nodes_evaluated(), layout.node_count() / 4);
    const int64_t first_evaluated = lazy.nodes_evaluated();
    EXPECT_GT(first_evaluated, 0);
    const bool data_space = metric == ErrorMetric::kMse || metric == ErrorMetric::kSnrmse;
    if (data_space) {
      EXPECT_LT(first_evaluated, inner / 2) << "of " << inner << " inner nodes";
    }
    for (double dx : {5.0, 40.0, -25.0}) {
      const TfTables edited = TfTables::Build(dragged_ct_bone(dx));
      lazy.set_transfer_function(edited);
      lazy_sel->set_transfer_function(edited);
      eager_sel->set_transfer_function(edited);
      eager_sel->set_errors(ct16->model->compute(edited, metric));
      const LodCut a = eager_sel->select(camera, reading, nullptr, 60);
      const LodCut b = lazy_sel->select(camera, reading, nullptr, 60);
      EXPECT_EQ(a.nodes, b.nodes) << "drag " << dx;
      // The data-space errors do not depend on the TF: only the nodes the new emptiness
      // lets the refinement reach are computed. (The image errors of the CT's blocks mostly
      // span the dragged point's levels: recomputed.)
      if (data_space) {
        EXPECT_LT(lazy.nodes_evaluated(), first_evaluated / 4) << "drag " << dx;
      }
      std::printf("%s drag %+.0f: %lld of %lld inner nodes recomputed (first TF: %lld)\n", error_metric_name(metric),
                  dx, static_cast<long long>(lazy.nodes_evaluated()), static_cast<long long>(inner),
                  static_cast<long long>(first_evaluated));
    }
  }
}

// The per-node summary (storage/node_summary.h): a store this build imported opens with its
// summary file mapped, reading no node record, and the file's entries are byte for byte
// what the record pass builds (and Load: the same builder), ranges, bounds and all. The
// stores of earlier formats have none: they are opened by the record pass.
TEST(LazyErrors, TheSummaryFileOpensWithoutTheRecordsAndEqualsTheRecordPass) {
  int mapped = 0;
  for (Case& c : cases()) {
    SCOPED_TRACE(c.name);
    const bool older = c.name.find("format") != std::string::npos;
    EXPECT_EQ(c.opened->summary_mapped(), !older);
    EXPECT_TRUE(c.opened->summary_status().ok()) << c.opened->summary_status().ToString();
    auto again = ErrorModel::Open(*c.store, {}, 64 << 10);
    ASSERT_TRUE(again.ok());
    const ErrorModel::CacheStats st = again->cache_stats();
    EXPECT_EQ(st.record_reads, older ? again->node_count() : 0);
    EXPECT_EQ(st.table_reads, 0);
    auto pass = ErrorModel::Open(*c.store, {}, 64 << 10, ErrorModel::SummarySource::kRecordPass);
    ASSERT_TRUE(pass.ok()) << pass.status().ToString();
    EXPECT_FALSE(pass->summary_mapped());
    EXPECT_EQ(pass->cache_stats().record_reads, pass->node_count());
    ASSERT_EQ(pass->node_count(), c.model->node_count());
    ASSERT_EQ(again->node_count(), c.model->node_count());
    EXPECT_EQ(again->exact_ranges(), pass->exact_ranges());
    int64_t differ = 0;
    for (int64_t i = 0; i < pass->node_count(); ++i) {
      if (std::memcmp(&again->summary(i), &pass->summary(i), sizeof(SummaryEntry)) != 0) ++differ;
      if (std::memcmp(&c.model->summary(i), &pass->summary(i), sizeof(SummaryEntry)) != 0) ++differ;
    }
    EXPECT_EQ(differ, 0);
    // Mapped, the model holds nothing per node.
    if (again->summary_mapped()) {
      ++mapped;
      EXPECT_LT(again->memory_bytes(), pass->memory_bytes());
      EXPECT_LT(again->memory_bytes(), 4096);
    }
  }
  EXPECT_GE(mapped, 5);
}

// Flips one bit of the byte `from_end` bytes before the end of `file`.
void flip_byte(const std::string& file, std::streamoff from_end) {
  std::fstream f(file, std::ios::in | std::ios::out | std::ios::binary);
  f.seekg(-from_end, std::ios::end);
  char b = 0;
  f.read(&b, 1);
  b ^= 0x10;
  f.seekp(-from_end, std::ios::end);
  f.write(&b, 1);
}

// Writes `version` into a derived file's header (at byte 16, as both the summary and the
// tables file keep it) and seals the header again: its last 8 bytes are the XXH3-64 of the
// bytes before them.
void set_version_and_reseal(const std::string& file, size_t header_bytes, uint32_t version) {
  std::fstream f(file, std::ios::in | std::ios::out | std::ios::binary);
  std::vector<char> header(header_bytes);
  f.read(header.data(), static_cast<std::streamsize>(header.size()));
  std::memcpy(header.data() + 16, &version, 4);
  const uint64_t seal = XXH3_64bits(header.data(), header_bytes - 8);
  std::memcpy(header.data() + header_bytes - 8, &seal, 8);
  f.seekp(0);
  f.write(header.data(), static_cast<std::streamsize>(header.size()));
}

// `voltree summarize` adds the summary to an older store in place: then it opens mapped,
// with the record pass's entries and the same lazy errors; a second run leaves it; a
// damaged summary is not used (the record pass instead, and summary_status says why), and
// `voltree verify` reports it.
TEST(LazyErrors, SummarizeAddsTheSummaryToAnOlderStoreInPlace) {
  testing::TempDir dir;
  const std::string src = std::string(VOLTREE_SOURCE_DIR) + "/tests/data/wide_format3.voltree";
  const std::string path = dir.path + "/wide.voltree";
  std::filesystem::copy(src, path, std::filesystem::copy_options::recursive);
  {
    auto s = Store::Open(path);
    ASSERT_TRUE(s.ok());
    auto m = ErrorModel::Open(**s);
    ASSERT_TRUE(m.ok());
    EXPECT_FALSE(m->summary_mapped());
  }
  auto r = run_voltree("summarize " + path);
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("summary of"), std::string::npos) << r.out;
  EXPECT_TRUE(std::filesystem::exists(path + "/summary"));
  EXPECT_FALSE(std::filesystem::exists(path + "/summary.partial"));
  {
    auto s = Store::Open(path);
    ASSERT_TRUE(s.ok());
    auto m = ErrorModel::Open(**s);
    auto pass = ErrorModel::Open(**s, {}, 16 << 20, ErrorModel::SummarySource::kRecordPass);
    auto eager = ErrorModel::Load(**s);
    ASSERT_TRUE(m.ok() && pass.ok() && eager.ok());
    EXPECT_TRUE(m->summary_mapped());
    EXPECT_EQ(m->cache_stats().record_reads, 0);
    ASSERT_EQ(m->node_count(), pass->node_count());
    for (int64_t i = 0; i < m->node_count(); ++i)
      ASSERT_EQ(std::memcmp(&m->summary(i), &pass->summary(i), sizeof(SummaryEntry)), 0) << i;
    EXPECT_FALSE(m->exact_ranges());  // format 3: the ranges bounded, as the record pass bounds them
    const std::vector<TfTables> tfs = transfer_functions();
    ASSERT_FALSE(tfs.empty());
    LazyErrors lazy(*m);
    for (ErrorMetric metric : kMetrics) {
      const NodeErrors e = eager->compute(tfs[0], metric);
      lazy.set_metric(metric);
      lazy.set_transfer_function(tfs[0]);
      for (int64_t i = 0; i < m->node_count(); ++i) ASSERT_EQ(lazy.error(i), e.error[i]) << i;
    }
  }
  r = run_voltree("summarize " + path);
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("nothing to do"), std::string::npos) << r.out;
  EXPECT_EQ(run_voltree("verify -q " + path).code, 0);
  // One byte of the entries flipped: the chunk's checksum fails.
  flip_byte(path + "/summary", 5);
  {
    auto s = Store::Open(path);
    ASSERT_TRUE(s.ok());
    auto m = ErrorModel::Open(**s);
    ASSERT_TRUE(m.ok());
    EXPECT_FALSE(m->summary_mapped());
    EXPECT_NE(m->summary_status().ToString().find("checksum"), std::string::npos) << m->summary_status().ToString();
  }
  r = run_voltree("verify -q " + path);
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("summary"), std::string::npos) << r.err;
  r = run_voltree("summarize " + path);
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_EQ(run_voltree("verify -q " + path).code, 0);
  // A file of an older version (its header says version 1, sealed again): not read, not
  // damage either; info and verify say so, and summarize rewrites it without --force.
  set_version_and_reseal(path + "/summary", 64, kSummaryVersion - 1);
  {
    auto s = Store::Open(path);
    ASSERT_TRUE(s.ok());
    auto m = ErrorModel::Open(**s);
    ASSERT_TRUE(m.ok());
    EXPECT_FALSE(m->summary_mapped());
    EXPECT_TRUE(m->summary_status().IsUnsupported()) << m->summary_status().ToString();
  }
  r = run_voltree("verify --json " + path);
  EXPECT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("\"summary\":\"outdated\""), std::string::npos) << r.out;
  r = run_voltree("info --json " + path);
  EXPECT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("\"summary\":\"outdated\""), std::string::npos) << r.out;
  r = run_voltree("summarize " + path);
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("written"), std::string::npos) << r.out;
  r = run_voltree("info --json " + path);
  EXPECT_NE(r.out.find("\"summary\":\"ok\""), std::string::npos) << r.out;
  EXPECT_EQ(run_voltree("summarize").code, 2);
  EXPECT_EQ(run_voltree("summarize " + dir.path + "/nope.voltree").code, 1);
  // An empty file (a copy cut short): info and verify both call it damaged (info said
  // "none", as for a store with no summary), and summarize rewrites it without --force.
  std::filesystem::resize_file(path + "/summary", 0);
  r = run_voltree("info --json " + path);
  EXPECT_NE(r.out.find("\"summary\":\"damaged\""), std::string::npos) << r.out;
  r = run_voltree("verify --json " + path);
  EXPECT_EQ(r.code, 1) << r.err;
  EXPECT_NE(r.out.find("\"summary\":\"damaged\""), std::string::npos) << r.out;
  ASSERT_EQ(run_voltree("summarize " + path).code, 0);
  r = run_voltree("info --json " + path);
  EXPECT_NE(r.out.find("\"summary\":\"ok\""), std::string::npos) << r.out;
  // A directory where the file goes is not replaced, and no scratch file is left.
  std::filesystem::remove(path + "/summary");
  std::filesystem::create_directory(path + "/summary");
  r = run_voltree("summarize --force " + path);
  EXPECT_EQ(r.code, 1) << r.err;
  EXPECT_NE(r.err.find("is a directory"), std::string::npos) << r.err;
  EXPECT_TRUE(std::filesystem::is_directory(path + "/summary"));
  EXPECT_FALSE(std::filesystem::exists(path + "/summary.partial"));
}


// Per node of a model, what its tables' view holds: the valid voxels and a hash of each of
// its three tables, through the pass every image error's bounds use.
std::vector<uint64_t> view_hashes(const ErrorModel& m) {
  std::vector<uint64_t> out(static_cast<size_t>(m.node_count()) * 4, 0);
  Status st = ErrorModelPassTest::for_each_view(m, [&](int64_t i, const auto& v) {
    uint64_t* h = &out[static_cast<size_t>(i) * 4];
    h[0] = v.valid_voxels;
    h[1] = XXH3_64bits(v.entries, static_cast<size_t>(v.entries_end - v.entries) * sizeof(TableCell));
    h[2] = XXH3_64bits(v.marginal, static_cast<size_t>(v.marginal_end - v.marginal) * sizeof(TableBin));
    h[3] = XXH3_64bits(v.hist, static_cast<size_t>(v.hist_end - v.hist) * sizeof(TableBin));
    return Status::Ok();
  });
  EXPECT_TRUE(st.ok()) << st.ToString();
  return out;
}

// A copy of a store of the suite, in `dir`, with its tables file written by the real
// `voltree summarize --tables`.
std::string copy_with_tables(const testing::TempDir& dir, const Case& c) {
  const std::string path = dir.path + "/" + c.name + ".voltree";
  std::filesystem::copy(c.store->path(), path, std::filesystem::copy_options::recursive);
  std::filesystem::remove(path + "/lock.mdb");
  auto r = run_voltree("summarize --tables -q " + path);
  EXPECT_EQ(r.code, 0) << c.name << ": " << r.err;
  EXPECT_NE(r.out.find("tables of"), std::string::npos) << r.out;
  EXPECT_FALSE(std::filesystem::exists(path + "/tables.partial"));
  return path;
}

// With the tables file (summarize --tables), a store-backed model maps it: every node's
// tables are those the store decodes to, the lazy errors are the eager pass's bit for bit
// for every TF and metric, and no table is read from the store or held in the cache.
TEST(LazyErrors, TheTablesFileIsMappedAndItsErrorsAreTheEagerOnesReadingNoTable) {
  ASSERT_GE(cases().size(), 6u);
  testing::TempDir dir;
  const std::vector<TfTables> tfs = transfer_functions();
  for (Case& c : cases()) {
    SCOPED_TRACE(c.name);
    const std::string path = copy_with_tables(dir, c);
    auto s = Store::Open(path);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    auto m = ErrorModel::Open(**s);
    ASSERT_TRUE(m.ok()) << m.status().ToString();
    EXPECT_TRUE(m->tables_mapped());
    EXPECT_TRUE(m->tables_status().ok()) << m->tables_status().ToString();
    EXPECT_GT(m->tables_file_bytes(), 64);
    ASSERT_EQ(m->node_count(), c.model->node_count());
    EXPECT_EQ(view_hashes(*m), view_hashes(*c.opened));
    EXPECT_EQ(view_hashes(*m), view_hashes(*c.model));
    LazyErrors lazy(*m);
    for (const TfTables& tf : tfs) {
      for (ErrorMetric metric : kMetrics) {
        const NodeErrors eager = c.model->compute(tf, metric);
        lazy.set_metric(metric);
        lazy.set_transfer_function(tf);
        int64_t wrong = 0;
        for (int64_t i = 0; i < m->node_count(); ++i) wrong += lazy.error(i) != eager.error[i];
        EXPECT_EQ(wrong, 0) << error_metric_name(metric);
        EXPECT_EQ(lazy.normaliser(), eager.normaliser);
      }
    }
    // The image metric's X is the file's: no pass over the tables (its progress never
    // reported), and the same bounds as the pass builds, so the branch and bound evaluates
    // the same nodes. The other image readings still make their pass.
    for (ErrorMetric metric : {ErrorMetric::kImage, ErrorMetric::kImageCd}) {
      LazyErrors fresh(*m), passed(*c.opened);
      int64_t reports = 0;
      fresh.set_pass_progress([&](int64_t, int64_t) { ++reports; });
      fresh.set_transfer_function(tfs[0]);
      passed.set_transfer_function(tfs[0]);
      fresh.set_metric(metric);
      passed.set_metric(metric);
      if (metric == ErrorMetric::kImage) EXPECT_EQ(reports, 0);
      else EXPECT_GT(reports, 0);
      fresh.normaliser();
      passed.normaliser();
      EXPECT_EQ(fresh.nodes_evaluated(), passed.nodes_evaluated()) << error_metric_name(metric);
      EXPECT_EQ(fresh.normaliser(), passed.normaliser());
    }
    m->read_tables_into_cache(lazy.tables_the_pass_spared(), nullptr, 2);
    const ErrorModel::CacheStats st = m->cache_stats();
    EXPECT_EQ(st.table_reads, 0);
    EXPECT_EQ(st.cached_bytes, 0);
    EXPECT_TRUE(m->status().ok()) << m->status().ToString();
    auto r = run_voltree("info --json " + path);
    EXPECT_NE(r.out.find("\"tables_file\":\"ok\""), std::string::npos) << r.out;
    r = run_voltree("verify --json " + path);
    EXPECT_EQ(r.code, 0) << r.err;
    EXPECT_NE(r.out.find("\"tables_file\":\"ok\""), std::string::npos) << r.out;
  }
}

// The file is derived data: one that is damaged, of another store, or of another version
// costs time, never a wrong error. A chunk that fails its check is read from the store
// (tables_status says which); a file that is not this store's is not mapped; verify
// reports the damage, and summarize --tables rewrites what is not valid.
TEST(LazyErrors, ADamagedOrForeignTablesFileIsNotUsedAndTheErrorsStayExact) {
  testing::TempDir dir;
  const Case* rm = nullptr;
  const Case* mri = nullptr;
  for (const Case& c : cases()) {
    if (c.name == "rm") rm = &c;
    if (c.name == "mri") mri = &c;
  }
  ASSERT_TRUE(rm != nullptr && mri != nullptr);
  const std::string path = copy_with_tables(dir, *rm);
  const std::vector<TfTables> tfs = transfer_functions();
  ASSERT_FALSE(tfs.empty());
  auto expect_exact = [&](const ErrorModel& m) {
    LazyErrors lazy(m);
    const NodeErrors eager = rm->model->compute(tfs[0], ErrorMetric::kImage);
    lazy.set_metric(ErrorMetric::kImage);
    lazy.set_transfer_function(tfs[0]);
    int64_t wrong = 0;
    for (int64_t i = 0; i < m.node_count(); ++i) wrong += lazy.error(i) != eager.error[i];
    EXPECT_EQ(wrong, 0);
  };
  // A byte of the bounds section (the file's end: 16 floats a node) flipped: the pass
  // builds X instead.
  const std::streamoff bounds_bytes = static_cast<std::streamoff>(rm->model->node_count()) * 16 * 4;
  flip_byte(path + "/tables", 5);
  {
    auto s = Store::Open(path);
    ASSERT_TRUE(s.ok());
    auto m = ErrorModel::Open(**s);
    ASSERT_TRUE(m.ok());
    EXPECT_TRUE(m->tables_mapped());
    expect_exact(*m);
    EXPECT_NE(m->tables_status().ToString().find("bounds section"), std::string::npos)
        << m->tables_status().ToString();
  }
  flip_byte(path + "/tables", 5);  // back
  // A byte of the last chunk flipped: the header and directory still hold.
  flip_byte(path + "/tables", bounds_bytes + 5);
  {
    auto s = Store::Open(path);
    ASSERT_TRUE(s.ok());
    auto m = ErrorModel::Open(**s);
    ASSERT_TRUE(m.ok());
    EXPECT_TRUE(m->tables_mapped());
    expect_exact(*m);
    EXPECT_NE(m->tables_status().ToString().find("checksum"), std::string::npos) << m->tables_status().ToString();
    EXPECT_GT(m->cache_stats().table_reads, 0);
    EXPECT_TRUE(m->status().ok()) << m->status().ToString();
  }
  auto r = run_voltree("verify -q " + path);
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("tables file"), std::string::npos) << r.err;
  r = run_voltree("info --json " + path);
  EXPECT_EQ(r.code, 0) << r.err;
  r = run_voltree("summarize --tables -q " + path);
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("tables of"), std::string::npos) << r.out;
  EXPECT_EQ(run_voltree("verify -q " + path).code, 0);
  r = run_voltree("summarize --tables -q " + path);
  EXPECT_NE(r.out.find("has a valid tables file"), std::string::npos) << r.out;
  // The rm store's file in the MRI's store: another header, not mapped.
  const std::string other = dir.path + "/mri-with-rm-tables.voltree";
  std::filesystem::copy(mri->store->path(), other, std::filesystem::copy_options::recursive);
  std::filesystem::copy_file(path + "/tables", other + "/tables");
  {
    auto s = Store::Open(other);
    ASSERT_TRUE(s.ok());
    auto m = ErrorModel::Open(**s);
    ASSERT_TRUE(m.ok());
    EXPECT_FALSE(m->tables_mapped());
    EXPECT_NE(m->tables_status().ToString().find("another store"), std::string::npos)
        << m->tables_status().ToString();
  }
  r = run_voltree("verify -q " + other);
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("tables file"), std::string::npos) << r.err;
  // A later version (the header sealed again): not read, not damage.
  set_version_and_reseal(path + "/tables", 128, kTablesVersion + 1);
  {
    auto s = Store::Open(path);
    ASSERT_TRUE(s.ok());
    auto m = ErrorModel::Open(**s);
    ASSERT_TRUE(m.ok());
    EXPECT_FALSE(m->tables_mapped());
    EXPECT_TRUE(m->tables_status().IsUnsupported()) << m->tables_status().ToString();
    expect_exact(*m);
  }
  r = run_voltree("verify --json " + path);
  EXPECT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("\"tables_file\":\"outdated\""), std::string::npos) << r.out;
  // A directory where the file goes is not replaced, and no scratch file is left.
  std::filesystem::remove(path + "/tables");
  std::filesystem::create_directory(path + "/tables");
  r = run_voltree("summarize --tables -q " + path);
  EXPECT_EQ(r.code, 1) << r.err;
  EXPECT_NE(r.err.find("is a directory"), std::string::npos) << r.err;
  EXPECT_TRUE(std::filesystem::is_directory(path + "/tables"));
  EXPECT_FALSE(std::filesystem::exists(path + "/tables.partial"));
}

// Once an evaluation reached a quarter or more of the inner nodes it could, the next TF's
// pair errors are computed ahead on the cores (LazyErrors::pairs_ahead): the errors are the
// eager pass's bit for bit with it and without it, on every store of the suite, over a
// series of edits (so that kept subtrees and changed ones meet), store-backed and resident.
TEST(LazyErrors, PairErrorsComputedAheadGiveTheSameBitsAsOnDemand) {
  ASSERT_GE(cases().size(), 6u);
  std::vector<TfTables> tfs = transfer_functions();
  ASSERT_EQ(tfs.size(), 3u);
  tfs.push_back(TfTables::Build(dragged_ct_bone(40)));
  tfs.push_back(tfs[0]);
  int64_t ahead_total = 0;
  for (Case& c : cases()) {
    for (const ErrorModel* model : {c.model.get(), c.opened.get()}) {
      for (ErrorMetric metric : {ErrorMetric::kImage, ErrorMetric::kImageCd, ErrorMetric::kImageDe}) {
        SCOPED_TRACE(c.name + (model->resident() ? " resident " : " store-backed ") + error_metric_name(metric));
        LazyErrors with(*model), without(*model);
        without.set_pairs_ahead_allowed(false);
        for (LazyErrors* l : {&with, &without}) l->set_metric(metric);
        for (size_t t = 0; t < tfs.size(); ++t) {
          const NodeErrors eager = c.model->compute(tfs[t], metric);
          for (LazyErrors* l : {&with, &without}) l->set_transfer_function(tfs[t]);
          EXPECT_EQ(with.normaliser(), eager.normaliser) << "tf " << t;
          EXPECT_EQ(without.normaliser(), eager.normaliser) << "tf " << t;
          EXPECT_EQ(without.pairs_ahead(), 0);
          ahead_total += with.pairs_ahead();
          int64_t wrong = 0;
          for (int64_t i = 0; i < model->node_count(); ++i)
            wrong += with.error(i) != eager.error[i] || without.error(i) != eager.error[i];
          EXPECT_EQ(wrong, 0) << "tf " << t;
          // The search is the same: the same nodes evaluated.
          EXPECT_EQ(with.nodes_evaluated(), without.nodes_evaluated()) << "tf " << t;
        }
      }
    }
  }
  EXPECT_GT(ahead_total, 0);  // the path was taken
}

}  // namespace
}  // namespace render
}  // namespace voltree
