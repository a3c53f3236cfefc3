// LOD selection on the imported CT: the importance metrics, the greedy cut (budget, exact
// cover of the visible non-empty region, front-to-back order) and `voltree render
// --budget --metric --json`.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <set>

#include "render/camera.h"
#include "render/lod.h"
#include "render/visibility_order.h"
#include "render_test_util.h"
#include "storage/errors.h"
#include "storage/store.h"

namespace voltree::render {
namespace {

using testing::run_voltree;

using testing::ct_store;

struct Ct {
  std::unique_ptr<Store> store;
  ErrorModel model;
  TransferFunction tf;
};

// The CT fixture every LOD test shares. Without it no test here can run: a missing
// sample or a failed import ends the binary with the reason (not a crash further on).
Ct& ct() {
  static Ct* c = [] {
    auto die = [](const std::string& why) {
      std::fprintf(stderr, "lod tests: the CT fixture: %s (data/samples: scripts/fetch-samples.sh)\n",
                   why.c_str());
      std::exit(1);
    };
    auto* out = new Ct;
    if (ct_store().empty()) die("importing data/samples/cranium.raw failed");
    auto s = Store::Open(ct_store());
    if (!s.ok()) die(s.status().ToString());
    out->store = std::move(*s);
    auto m = ErrorModel::Load(*out->store);
    if (!m.ok()) die(m.status().ToString());
    out->model = std::move(*m);
    auto tf = TransferFunction::Load("ct-bone");
    if (!tf.ok()) die(tf.status().ToString());
    out->tf = *tf;
    return out;
  }();
  return *c;
}

LodSelector make_selector(LodMetric metric) {
  Ct& c = ct();
  auto s = LodSelector::Create(c.model, c.store->layout(), c.store->meta().spacing);
  EXPECT_TRUE(s.ok()) << s.status().ToString();
  s->set_transfer_function(c.tf);
  s->set_errors(c.model.compute(c.tf, error_metric_for(metric)));
  return std::move(*s);
}

Camera camera_for(const View& v, int w = 96, int h = 96) {
  const Ct& c = ct();
  const Dims3 d = c.store->layout().dims();
  const Vec3 sp = c.store->meta().spacing;
  return Camera::Orbit(v, {d.x * sp.x, d.y * sp.y, d.z * sp.z}, w, h);
}

// Every leaf is covered by at most one node of the cut (itself or an ancestor), and by
// exactly one unless a node on its path is empty under the TF or outside the frustum.
void expect_exact_cover(const LodSelector& s, const Camera& camera, const std::vector<NodeId>& cut) {
  const Layout& layout = s.layout();
  std::set<uint64_t> in_cut;
  for (NodeId n : cut) EXPECT_TRUE(in_cut.insert(n.raw()).second) << "duplicate node";
  int64_t holes = 0, overlaps = 0, covered = 0;
  for (NodeId leaf : layout.level_nodes(layout.leaf_level())) {
    int hits = 0;
    bool dead = false;
    for (NodeId n = leaf;; n = layout.parent(n)) {
      if (in_cut.count(n.raw())) ++hits;
      const int64_t i = s.index_of(n);
      Vec3 lo, hi;
      s.physical_box(i, &lo, &hi);
      if (s.is_empty(i) || camera.screen_rect(lo, hi).empty()) dead = true;
      if (n.level() == 0) break;
    }
    if (hits > 1) ++overlaps;
    if (hits == 0 && !dead) ++holes;
    covered += hits;
  }
  EXPECT_EQ(overlaps, 0);
  EXPECT_EQ(holes, 0);
  EXPECT_GT(covered, 0);
}

TEST(Lod, MetricNames) {
  for (LodMetric m : {LodMetric::kImage, LodMetric::kMse, LodMetric::kSnrmse, LodMetric::kScreen,
                      LodMetric::kImageHistogram, LodMetric::kMsePaper, LodMetric::kSnrmsePaper}) {
    EXPECT_EQ(parse_lod_metric(lod_metric_name(m)), m);
  }
  EXPECT_EQ(error_metric_for(LodMetric::kMsePaper), ErrorMetric::kMse);
  EXPECT_EQ(error_metric_for(LodMetric::kSnrmsePaper), ErrorMetric::kSnrmse);
  EXPECT_FALSE(parse_lod_metric("psnr").has_value());
}

// The readings as orthogonal choices: each preset is one combination of the factors, and a
// flag changes exactly its factor of the importance.
TEST(Lod, ReadingsAreFactorsOfOneProduct) {
  for (LodMetric m : {LodMetric::kImage, LodMetric::kMse, LodMetric::kSnrmse, LodMetric::kScreen,
                      LodMetric::kImageHistogram, LodMetric::kMsePaper, LodMetric::kSnrmsePaper}) {
    EXPECT_EQ(preset_of(reading_preset(m)), m);
    EXPECT_EQ(reading_label(reading_preset(m)), lod_metric_name(m));
  }
  LodReading custom = reading_preset(LodMetric::kScreen);
  custom.error = ErrorMetric::kImageDe;
  EXPECT_FALSE(preset_of(custom).has_value());
  EXPECT_EQ(reading_label(custom), "error=image-de emission=none thickness=off area=on visibility=on");
  for (LodThickness t : {LodThickness::kOff, LodThickness::kOn, LodThickness::kOpacity})
    EXPECT_EQ(parse_lod_thickness(lod_thickness_name(t)), t);
  for (LodEmission e : {LodEmission::kMean, LodEmission::kHistogram, LodEmission::kNone})
    EXPECT_EQ(parse_lod_emission(lod_emission_name(e)), e);

  LodSelector s = make_selector(LodMetric::kImage);
  const Camera camera = camera_for(View{30, 15, 1});
  std::vector<float> nu(s.node_count(), 0.5f);
  auto importance = [&](const LodReading& r, const float* v = nullptr) {
    std::vector<double> imp;
    s.prioritise(camera, r, v, &imp);
    return imp;
  };
  // image-hist: under ct-bone most means are transparent (Eqn 5's emission 0).
  const LodReading image = reading_preset(LodMetric::kImageHistogram);
  LodReading no_area = image, no_thickness = image, no_emission = image, opacity = image, no_vis = image;
  no_area.area = false;
  no_thickness.thickness = LodThickness::kOff;
  no_emission.emission = LodEmission::kNone;
  opacity.thickness = LodThickness::kOpacity;
  no_vis.visibility = false;
  const auto full = importance(image), a = importance(no_area), t = importance(no_thickness),
             e = importance(no_emission), o = importance(opacity), half = importance(image, nu.data()),
             ignored = importance(no_vis, nu.data());
  std::vector<double> tie;
  std::vector<uint8_t> inside;
  std::vector<double> scratch;
  s.prioritise(camera, image, nullptr, &scratch, &tie, &inside);
  Ct& c = ct();
  const NodeErrors errors = c.model.compute(c.tf, ErrorMetric::kImage);
  int saturated = 0, checked = 0;
  for (int64_t i = 0; i < s.node_count(); ++i) {
    if (!inside[i] || full[i] == 0) continue;
    ++checked;
    const double tol = 1e-9 * full[i];
    EXPECT_NEAR(half[i], 0.5 * full[i], tol);
    EXPECT_EQ(ignored[i], full[i]);
    EXPECT_NEAR(e[i] * errors.histogram_emission[i], full[i], tol);  // E removed
    // T·A: dropping one factor leaves the other; their product is the tie-break e·t·a.
    EXPECT_NEAR(full[i] / a[i] * (full[i] / t[i]), tie[i] / errors.error[i], 1e-9 * tie[i] / errors.error[i]);
    // opacity: (1-(1-ᾱ)^t)/ᾱ <= t, equal as ᾱ -> 0.
    EXPECT_LE(o[i], full[i] * (1 + 1e-12));
    EXPECT_GT(o[i], 0);
    if (o[i] < 0.9 * full[i]) ++saturated;
  }
  EXPECT_GT(checked, 10);
  EXPECT_GT(saturated, 0) << "opaque blocks accumulate less than α·t";
}

TEST(Lod, CutNeverExceedsBudgetAndCoversExactlyOnce) {
  for (LodMetric metric : {LodMetric::kImage, LodMetric::kMse, LodMetric::kSnrmse, LodMetric::kScreen,
                           LodMetric::kImageHistogram}) {
    LodSelector s = make_selector(metric);
    for (const View& v : {View{30, 15, 1}, View{120, -30, 3}, View{0, 80, 1.5}}) {
      const Camera camera = camera_for(v);
      for (int64_t budget : {1, 7, 8, 50, 133, 400}) {
        SCOPED_TRACE(std::string(lod_metric_name(metric)) + " view " + v.ToString() +
                     " budget " + std::to_string(budget));
        const LodCut cut = s.select(camera, metric, nullptr, budget);
        EXPECT_LE(static_cast<int64_t>(cut.nodes.size()), budget);
        EXPECT_FALSE(cut.nodes.empty());
        int sum = 0;
        for (int n : cut.blocks_per_level) sum += n;
        EXPECT_EQ(sum, static_cast<int>(cut.nodes.size()));
        expect_exact_cover(s, camera, cut.nodes);
      }
    }
  }
}

TEST(Lod, BudgetIsUsedWhenTheTreeAllowsIt) {
  LodSelector s = make_selector(LodMetric::kImage);
  const Camera camera = camera_for(View{30, 15, 1});
  const LodCut all = s.select(camera, LodMetric::kImage, nullptr, 0);
  // Unlimited: every visible non-empty leaf, and only leaves.
  for (NodeId n : all.nodes) EXPECT_EQ(n.level(), s.layout().leaf_level());
  expect_exact_cover(s, camera, all.nodes);
  const int64_t total = static_cast<int64_t>(all.nodes.size());
  ASSERT_GT(total, 100);
  for (int64_t budget : {int64_t{60}, total / 2, total - 1}) {
    const LodCut cut = s.select(camera, LodMetric::kImage, nullptr, budget);
    // Refining adds up to 7 blocks, so the greedy stops within 7 of the budget.
    EXPECT_GE(static_cast<int64_t>(cut.nodes.size()), budget - 7);
    EXPECT_LE(static_cast<int64_t>(cut.nodes.size()), budget);
  }
  EXPECT_EQ(s.select(camera, LodMetric::kImage, nullptr, total + 100).nodes.size(), all.nodes.size());
}

TEST(Lod, CutIsFrontToBack) {
  LodSelector s = make_selector(LodMetric::kImage);
  const Camera camera = camera_for(View{200, 20, 1});
  const LodCut cut = s.select(camera, LodMetric::kImage, nullptr, 200);
  const Vec3 sp = s.spacing();
  const Vec3 eye{camera.eye().x / sp.x, camera.eye().y / sp.y, camera.eye().z / sp.z};
  const std::vector<size_t> order = front_to_back(s.layout(), cut.nodes, eye);
  for (size_t k = 0; k < order.size(); ++k) EXPECT_EQ(order[k], k);
}

TEST(Lod, EmptyAndOutsideBlocksCostNothing) {
  LodSelector s = make_selector(LodMetric::kImage);
  // Zoomed in: most of the volume is outside the frustum.
  const Camera camera = camera_for(View{30, 15, 4});
  const LodCut cut = s.select(camera, LodMetric::kImage, nullptr, 300);
  EXPECT_GT(cut.skipped_outside, 0);
  EXPECT_GT(cut.skipped_empty, 0);  // air under ct-bone
  for (NodeId n : cut.nodes) {
    const int64_t i = s.index_of(n);
    Vec3 lo, hi;
    s.physical_box(i, &lo, &hi);
    EXPECT_FALSE(s.is_empty(i));
    EXPECT_FALSE(camera.screen_rect(lo, hi).empty());
  }
}

TEST(Lod, ImportanceFollowsEqn5) {
  LodSelector s = make_selector(LodMetric::kImage);
  Ct& c = ct();
  const NodeErrors e = c.model.compute(c.tf, ErrorMetric::kImage);
  const Camera camera = camera_for(View{30, 15, 1});
  std::vector<double> imp, half, tie;
  s.prioritise(camera, LodMetric::kImage, nullptr, &imp, &tie);
  std::vector<float> nu(s.node_count(), 0.5f);
  s.prioritise(camera, LodMetric::kImage, nu.data(), &half);
  int positive = 0;
  for (int64_t i = 0; i < s.node_count(); ++i) {
    EXPECT_NEAR(half[i], 0.5 * imp[i], 1e-12 * (1 + imp[i]));
    if (e.emission[i] == 0 || e.error[i] == 0) {
      EXPECT_EQ(imp[i], 0);
    }
    // Eqn 5 is the emission times e·t·a·ν (the tie-break key).
    EXPECT_NEAR(imp[i], e.emission[i] * tie[i], 1e-12 * (1 + imp[i]));
    if (tie[i] > 0) ++positive;
  }
  EXPECT_GT(positive, 10);
  // image-hist: the same with the emission averaged over the node's histogram. Nodes whose
  // mean is invisible but which hold visible voxels (bone in air) keep an importance.
  std::vector<double> hist, hist_tie;
  s.prioritise(camera, LodMetric::kImageHistogram, nullptr, &hist, &hist_tie);
  int rescued = 0;
  for (int64_t i = 0; i < s.node_count(); ++i) {
    EXPECT_EQ(hist_tie[i], tie[i]);
    EXPECT_NEAR(hist[i], e.histogram_emission[i] * tie[i], 1e-12 * (1 + hist[i]));
    if (imp[i] == 0 && hist[i] > 0) ++rescued;
  }
  EXPECT_GT(rescued, 0);
  // A closer camera sees a node larger: a grows, so does the importance of the root.
  std::vector<double> near;
  s.prioritise(camera_for(View{30, 15, 0.5}), LodMetric::kImage, nullptr, &near);
  std::vector<double> far;
  s.prioritise(camera_for(View{30, 15, 0.25}), LodMetric::kImage, nullptr, &far);
  EXPECT_GE(near[0], far[0]);
}

// §V's baselines: the multiresolution error alone, whatever the visibility.
TEST(Lod, PaperBaselinesAreTheErrorAlone) {
  Ct& c = ct();
  const Camera camera = camera_for(View{30, 15, 1});
  std::vector<float> nu(c.model.node_count(), 0.25f);
  for (LodMetric m : {LodMetric::kMsePaper, LodMetric::kSnrmsePaper}) {
    LodSelector s = make_selector(m);
    const NodeErrors e = c.model.compute(c.tf, error_metric_for(m));
    std::vector<double> imp, with_nu;
    std::vector<uint8_t> inside;
    s.prioritise(camera, m, nullptr, &imp, nullptr, &inside);
    s.prioritise(camera, m, nu.data(), &with_nu);
    for (int64_t i = 0; i < s.node_count(); ++i) {
      EXPECT_EQ(imp[i], inside[i] ? e.error[i] : 0.0);
      EXPECT_EQ(with_nu[i], imp[i]);
    }
  }
  // mse (with ν) differs from mse-paper exactly by ν.
  LodSelector s = make_selector(LodMetric::kMse);
  std::vector<double> a, b;
  s.prioritise(camera, LodMetric::kMse, nu.data(), &a);
  s.prioritise(camera, LodMetric::kMsePaper, nu.data(), &b);
  for (int64_t i = 0; i < s.node_count(); ++i) EXPECT_NEAR(a[i], 0.25 * b[i], 1e-12);
}

TEST(Lod, MetricsChooseDifferentCuts) {
  const Camera camera = camera_for(View{30, 15, 1});
  std::set<std::vector<NodeId>> cuts;
  for (LodMetric m : {LodMetric::kImage, LodMetric::kMse, LodMetric::kScreen}) {
    LodSelector s = make_selector(m);
    std::vector<NodeId> nodes = s.select(camera, m, nullptr, 100).nodes;
    std::sort(nodes.begin(), nodes.end());
    cuts.insert(nodes);
  }
  EXPECT_GE(cuts.size(), 2u);
}

TEST(Lod, CmdRenderBudgetMetricJson) {
  testing::TempDir out;
  for (const char* metric : {"image", "mse", "snrmse", "screen", "mse-paper", "snrmse-paper"}) {
    auto r = run_voltree("render " + ct_store() + " --tf ct-bone --size 64x64 --budget 40 --metric " +
                         metric + " --json -o " + out.path + "/a.png");
    ASSERT_EQ(r.code, 0) << r.err;
    auto j = nlohmann::json::parse(r.out, nullptr, false);
    ASSERT_FALSE(j.is_discarded()) << r.out;
    EXPECT_EQ(j["metric"], metric);
    EXPECT_LE(j["blocks"].get<int>(), 40);
    EXPECT_GT(j["blocks"].get<int>(), 0);
    int sum = 0;
    for (auto& n : j["blocks_per_level"]) sum += n.get<int>();
    EXPECT_EQ(sum, j["blocks"].get<int>());
    for (const char* k : {"errors_ms", "visibility_ms", "prioritise_ms", "render_ms", "total_ms"}) {
      EXPECT_TRUE(j.contains(k)) << k;
    }
  }
  auto bad = run_voltree("render " + ct_store() + " --tf ct-bone --metric psnr -o " + out.path + "/b.png");
  EXPECT_EQ(bad.code, 2);
  // A preset with one factor overridden: the JSON names the full reading.
  auto custom = run_voltree("render " + ct_store() + " --tf ct-bone --size 64x64 --budget 40 --metric screen "
                            "--error image-de --thickness opacity --visibility off --json -o " + out.path + "/c.png");
  ASSERT_EQ(custom.code, 0) << custom.err;
  auto j = nlohmann::json::parse(custom.out, nullptr, false);
  ASSERT_FALSE(j.is_discarded()) << custom.out;
  EXPECT_EQ(j["metric"], "custom");
  EXPECT_EQ(j["reading"]["error"], "image-de");
  EXPECT_EQ(j["reading"]["emission"], "none");
  EXPECT_EQ(j["reading"]["thickness"], "opacity");
  EXPECT_EQ(j["reading"]["area"], true);
  EXPECT_EQ(j["reading"]["visibility"], false);
  EXPECT_EQ(j["visibility"], false);
  EXPECT_LE(j["blocks"].get<int>(), 40);
  // Flags that set a preset's own values leave it that preset.
  auto same = run_voltree("render " + ct_store() + " --tf ct-bone --size 64x64 --budget 40 --metric mse "
                          "--area off --emission none --json -o " + out.path + "/d.png");
  ASSERT_EQ(same.code, 0) << same.err;
  EXPECT_EQ(nlohmann::json::parse(same.out, nullptr, false)["metric"], "mse");
  for (const char* wrong : {"--area maybe", "--error psnr", "--emission max", "--thickness 2",
                            "--no-visibility --visibility on"}) {
    auto r = run_voltree("render " + ct_store() + " --tf ct-bone " + wrong + " -o " + out.path + "/e.png");
    EXPECT_EQ(r.code, 2) << wrong;
  }
  auto help = run_voltree("render --help");
  EXPECT_EQ(help.code, 0);
  for (const char* k : {"--error", "--emission", "--thickness", "--area", "--visibility", "mse-paper", "Eqn 5"})
    EXPECT_NE(help.out.find(k), std::string::npos) << k;
}

}  // namespace
}  // namespace voltree::render
