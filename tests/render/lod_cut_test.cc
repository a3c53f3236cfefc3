// The LOD cut, correct everywhere (issue 14), on real stores imported by the built
// `voltree import` and drawn by `voltree render` (real GL):
//  - thin opaque structures that the averaged inner levels make transparent are still
//    reached (subtree ranges, not the inner node's own min/max);
//  - a structure in a block's apron only: the LOD keeps the block the renderer draws;
//  - the 1500-HU TF on the CT: every visible leaf is reachable;
//  - cuts for growing budgets are nested and their quality does not get worse.
#include <gtest/gtest.h>

#include <cstdio>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <set>

#include "render/camera.h"
#include "render/image.h"
#include "render/lod.h"
#include "render/renderer.h"
#include "render/visibility.h"
#include "render_test_util.h"
#include "storage/errors.h"
#include "storage/store.h"
#include "storage/tf_tables.h"

namespace voltree::render {
namespace {

using testing::run_voltree;

// A u8 volume written as raw and imported (--block B): its store path.
std::string import_u8(const testing::TempDir& dir, const std::string& name, Dims3 d, int block,
                      const std::function<uint8_t(int64_t, int64_t, int64_t)>& value) {
  std::vector<uint8_t> v(static_cast<size_t>(d.count()));
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) v[static_cast<size_t>((z * d.y + y) * d.x + x)] = value(x, y, z);
  const std::string raw = dir.path + "/" + name + ".raw", store = dir.path + "/" + name + ".voltree";
  std::ofstream(raw, std::ios::binary).write(reinterpret_cast<const char*>(v.data()),
                                             static_cast<std::streamsize>(v.size()));
  auto r = run_voltree("import " + raw + " --dims " + d.ToString() + " --type u8 --block " +
                       std::to_string(block) + " -o " + store);
  EXPECT_EQ(r.code, 0) << r.err;
  return store;
}

// A TF file: white, opacity 0 up to `edge`, 1 from edge + 1 on, over [lo, hi].
std::string step_tf(const testing::TempDir& dir, const std::string& name, double lo, double edge,
                    double hi) {
  const std::string p = dir.path + "/" + name + ".json";
  nlohmann::json j = nlohmann::json::array(
      {{{"Name", name},
        {"RGBPoints", {lo, 1, 1, 1, hi, 1, 1, 1}},
        {"Points", {lo, 0, 0.5, 0, edge, 0, 0.5, 0, edge + 1, 1, 0.5, 0, hi, 1, 0.5, 0}}}});
  std::ofstream(p) << j.dump();
  return p;
}

struct Drawn {
  int blocks = -1, drawn = -1, leaves_in_cut = -1;
  Image image;
};

Drawn render(const std::string& store, const std::string& tf, int64_t budget,
             const std::string& extra = "") {
  testing::TempDir out;
  const std::string png = out.path + "/i.png";
  auto r = run_voltree("render " + store + " --tf " + tf + " --size 96x96 --json --budget " +
                       std::to_string(budget) + " " + extra + " -o " + png);
  EXPECT_EQ(r.code, 0) << r.err;
  Drawn d;
  auto j = nlohmann::json::parse(r.out, nullptr, false);
  if (r.code != 0 || j.is_discarded()) return d;
  d.blocks = j["blocks"].get<int>();
  d.drawn = j["drawn"].get<int>();
  d.leaves_in_cut = j["blocks_per_level"].back().get<int>();
  auto img = read_png(png);
  EXPECT_TRUE(img.ok());
  if (img.ok()) d.image = std::move(*img);
  return d;
}

// The same blocks drawn from a brick pool of another size sit at other atlas positions, and
// the GPU's trilinear filter (8 bits of sub-texel precision on llvmpipe) then rounds a few
// samples differently; under a step TF (opacity 0 -> 1 within one data unit) that flips
// one or two pixels (measured: 1 of 9216, ΔE 10). Same cut, same image up to that.
constexpr double kAtlasPct = 0.05;

int64_t foreground(const Image& img) {
  int64_t n = 0;
  for (size_t i = 0; i < img.rgb.size(); i += 3) n += img.rgb[i] + img.rgb[i + 1] + img.rgb[i + 2] > 0;
  return n;
}

// One- and two-voxel opaque slabs in air (128³, 32³ blocks, 3 levels): the inner levels
// average them below the TF's edge (transparent), so only subtree ranges reach them.
TEST(LodCut, ThinSlabsAreDrawnAtEveryBudget) {
  testing::TempDir dir;
  const std::string store = import_u8(dir, "slabs", {128, 128, 128}, 32, [](int64_t x, int64_t, int64_t z) {
    return static_cast<uint8_t>(z == 37 || x == 71 || x == 72 ? 255 : 0);
  });
  const std::string tf = step_tf(dir, "above200", 0, 200, 255);
  const Drawn full = render(store, tf, 0);
  ASSERT_GT(full.drawn, 0);
  ASSERT_GT(foreground(full.image), 96 * 96 / 10);
  std::printf("slabs: budget 0 draws %d of %d blocks\n", full.drawn, full.blocks);
  for (int64_t budget : {1, 4, 8, 9, 12, 15, 20, 27, 28, 29, 40, 64, 100, 1000}) {
    SCOPED_TRACE("budget " + std::to_string(budget));
    const Drawn d = render(store, tf, budget, "--metric mse");
    EXPECT_LE(d.blocks, budget);
    std::printf("slabs: budget %lld: %d blocks, %d drawn, %lld foreground pixels\n",
                static_cast<long long>(budget), d.blocks, d.drawn,
                static_cast<long long>(foreground(d.image)));
    if (budget >= full.drawn) {
      EXPECT_EQ(d.drawn, full.drawn);
      EXPECT_LE(testing::pct_noticeable(d.image, full.image), kAtlasPct);
    }
    // Whenever the budget can hold a leaf whatever the order (1 + 7 per level), the cut
    // holds leaves, and every leaf it holds is drawn: never a black image.
    if (budget >= 15) {
      EXPECT_GT(d.leaves_in_cut, 0);
      EXPECT_GT(foreground(d.image), 0);
    }
  }
}

// A two-voxel plane on the first voxel planes of a column of blocks (x = 32, 33; 16³
// blocks, 3 levels), opaque from 100 up, so that every level sees it (the root: 127): the
// blocks on the other side of the face (x 16..31) hold it only in their apron, and the
// renderer draws them; the LOD must keep them too (the record's own min/max say "air").
TEST(LodCut, APlaneInTheApronIsKept) {
  testing::TempDir dir;
  const std::string store = import_u8(dir, "plane", {64, 64, 64}, 16, [](int64_t x, int64_t, int64_t) {
    return static_cast<uint8_t>(x == 32 || x == 33 ? 255 : 0);
  });
  const std::string tf = step_tf(dir, "above100", 0, 100, 255);
  const Drawn full = render(store, tf, 0, "--view 60,20,1");
  std::printf("plane: budget 0 draws %d of %d blocks\n", full.drawn, full.blocks);
  EXPECT_EQ(full.drawn, 32);  // the column holding the plane and the one whose apron does
  for (int64_t budget : {32, 64, 100}) {
    const Drawn d = render(store, tf, budget, "--view 60,20,1 --metric mse");
    std::printf("plane: budget %lld: %d blocks, %d drawn\n", static_cast<long long>(budget), d.blocks, d.drawn);
    EXPECT_EQ(d.drawn, full.drawn) << budget;
    EXPECT_LE(testing::pct_noticeable(d.image, full.image), kAtlasPct) << budget;
  }
}

// The CT with a TF opaque only above 1500 HU: every visible leaf lies under nodes the LOD
// considers non-empty, the LOD's non-empty leaves are the blocks the renderer draws, and a
// budget that holds them all reproduces full resolution.
TEST(LodCut, Ct1500HuLeavesAreReachable) {
  const std::string& ct = testing::ct_store();
  ASSERT_FALSE(ct.empty());
  testing::TempDir dir;
  const std::string tf_path = step_tf(dir, "hu1500", -1024, 1500, 3071);
  auto tf = TransferFunction::Load(tf_path);
  ASSERT_TRUE(tf.ok()) << tf.status().ToString();
  auto store = Store::Open(ct);
  ASSERT_TRUE(store.ok());
  auto model = ErrorModel::Load(**store);
  ASSERT_TRUE(model.ok());
  EXPECT_TRUE(model->exact_ranges());
  const Layout& layout = (*store)->layout();
  const TfTables tables = TfTables::Build(*tf);
  int64_t visible_leaves = 0, under_old_empty = 0, unreachable = 0;
  for (NodeId leaf : layout.level_nodes(layout.leaf_level())) {
    const int64_t i = model->index_of(leaf);
    if (tables.transparent(model->subtree_min(i), model->subtree_max(i))) continue;
    ++visible_leaves;
    bool old_empty = false, dead = false;
    for (NodeId n = layout.parent(leaf);; n = layout.parent(n)) {
      const int64_t k = model->index_of(n);
      old_empty |= tables.transparent(model->record(k).min, model->record(k).max);
      dead |= tables.transparent(model->subtree_min(k), model->subtree_max(k));
      if (n.level() == 0) break;
    }
    under_old_empty += old_empty;
    unreachable += dead;
  }
  std::printf("ct 1500 HU: %lld non-empty leaves, %lld under an ancestor whose own min/max is "
              "transparent\n", static_cast<long long>(visible_leaves),
              static_cast<long long>(under_old_empty));
  EXPECT_GT(visible_leaves, 20);
  EXPECT_GT(under_old_empty, 0);  // what the record's own min/max would drop
  EXPECT_EQ(unreachable, 0);

  const Drawn full = render(ct, tf_path, 0);
  EXPECT_EQ(full.drawn, visible_leaves);  // renderer and LOD: one emptiness rule
  ASSERT_GT(foreground(full.image), 0);
  for (int64_t budget : {visible_leaves, int64_t{256}}) {
    for (const char* metric : {"image", "mse"}) {
      const Drawn d = render(ct, tf_path, budget, std::string("--metric ") + metric);
      EXPECT_EQ(d.drawn, full.drawn) << metric << " " << budget;
      EXPECT_LE(testing::pct_noticeable(d.image, full.image), kAtlasPct) << metric << " " << budget;
    }
  }
}

// Cuts for growing budgets are nested (one refinement order, longest prefix), and the
// image's quality (% ΔE ≥ 6 against full resolution) does not get worse as the budget grows.
TEST(LodCut, CutsAreNestedAndQualityIsMonotone) {
  const std::string& ct = testing::ct_store();
  ASSERT_FALSE(ct.empty());
  auto store = Store::Open(ct);
  ASSERT_TRUE(store.ok());
  auto model = ErrorModel::Load(**store);
  ASSERT_TRUE(model.ok());
  auto tf = TransferFunction::Load("ct-bone");
  ASSERT_TRUE(tf.ok());
  const Layout& layout = (*store)->layout();
  const Vec3 sp = (*store)->meta().spacing;
  const Dims3 d = layout.dims();
  const TfTables tables = TfTables::Build(*tf);
  for (LodMetric metric : {LodMetric::kImage, LodMetric::kMse, LodMetric::kMsePaper, LodMetric::kScreen}) {
    SCOPED_TRACE(lod_metric_name(metric));
    auto s = LodSelector::Create(*model, layout, sp);
    ASSERT_TRUE(s.ok());
    s->set_transfer_function(tables);
    s->set_errors(model->compute(tables, error_metric_for(metric)));
    const Camera camera = Camera::Orbit(View{30, 15, 1}, {d.x * sp.x, d.y * sp.y, d.z * sp.z}, 96, 96);
    std::set<uint64_t> prev_refined, prev_cut;
    for (int64_t budget = 1; budget <= 260; ++budget) {
      const LodCut cut = s->select(camera, metric, nullptr, budget);
      ASSERT_LE(static_cast<int64_t>(cut.nodes.size()), budget);
      std::set<uint64_t> refined, in_cut;
      for (NodeId n : cut.nodes) {
        in_cut.insert(n.raw());
        for (NodeId a = n; a.level() > 0;) {
          a = layout.parent(a);
          refined.insert(a.raw());
        }
      }
      // Every refinement of the smaller budget's cut is in this one, and each of its nodes
      // is still here or refined.
      for (uint64_t r : prev_refined) ASSERT_TRUE(refined.count(r)) << "budget " << budget;
      for (uint64_t c : prev_cut) ASSERT_TRUE(in_cut.count(c) || refined.count(c)) << "budget " << budget;
      prev_refined = std::move(refined);
      prev_cut = std::move(in_cut);
    }
  }
  // Quality through `voltree render` (visibility on, as by default).
  const Drawn full = render(ct, "ct-bone", 0);
  const int64_t leaves = layout.grid(layout.leaf_level()).count();
  for (const char* metric : {"image", "mse"}) {
    double prev = 100;
    for (int64_t budget : {int64_t{8}, int64_t{24}, int64_t{64}, int64_t{128}, leaves}) {
      const Drawn dd = render(ct, "ct-bone", budget, std::string("--metric ") + metric);
      const double pct = testing::pct_noticeable(dd.image, full.image);
      std::printf("ct-bone %s budget %lld: %d blocks, %.2f%% dE>=6\n", metric,
                  static_cast<long long>(budget), dd.blocks, pct);
      EXPECT_LE(pct, prev + 0.5) << metric << " budget " << budget;  // ties and noise
      prev = std::min(prev, pct);
      if (budget == leaves) {
        EXPECT_EQ(pct, 0.0) << metric;
      }
    }
  }
}


// One sampling of the TF everywhere: the renderer's table (and so its cull), the LOD's
// and the visibility's opacity are TfTables::Build(tf), also for a TF of one point (whose
// domain is widened by ±0.5 alike; before, the LOD took a span of 1 from lo and the
// visibility mapped every value to entry 0).
TEST(LodCut, OneSampledTransferFunction) {
  GlContext* ctx = testing::context();
  ASSERT_NE(ctx, nullptr);
  testing::MemoryVolume mv({32, 32, 32}, {16, 16, 16}, DataType::kU8, {1, 1, 1},
                           [](int64_t x, int64_t y, int64_t z) { return static_cast<double>((x * 7 + y * 3 + z) % 256); });
  auto r = Renderer::Create(*ctx, mv.geometry(), RenderOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  auto step = TransferFunction::FromPoints({{0, 1, 1, 1}, {255, 1, 0, 0}},
                                           {{0, 0, 0.5, 0}, {120, 0, 0.5, 0}, {121, 1, 0.5, 0}, {255, 1, 0.5, 0}});
  auto point = TransferFunction::FromPoints({{100, 1, 1, 1}}, {{100, 0.5, 0.5, 0}});
  ASSERT_TRUE(step.ok() && point.ok());
  for (const TransferFunction& tf : {*step, *point}) {
    const TfTables t = TfTables::Build(tf);
    ASSERT_TRUE((*r)->set_transfer_function(tf).ok());
    const TfTables& rt = (*r)->tf_tables();
    EXPECT_EQ(rt.lo(), t.lo());
    EXPECT_EQ(rt.hi(), t.hi());
    ASSERT_EQ(rt.entries(), t.entries());
    for (int v = -10; v < 270; ++v) {
      EXPECT_EQ(rt.transparent(v, v), t.transparent(v, v)) << v;
      EXPECT_EQ(rt.coordinate(v + 0.25), t.coordinate(v + 0.25));
    }
    const int level = 1;
    auto a = make_opacity_volume(mv.layout(), {1, 1, 1}, level, mv.level(level), tf);
    auto b = make_opacity_volume(mv.layout(), {1, 1, 1}, level, mv.level(level), t);
    ASSERT_TRUE(a.ok() && b.ok());
    EXPECT_EQ(a->kappa, b->kappa);
  }
  EXPECT_TRUE(TfTables::Build(*step).transparent(0, 119));
  EXPECT_FALSE(TfTables::Build(*step).transparent(0, 121));
  EXPECT_EQ(TfTables::Build(*point).lo(), 99.5);
  EXPECT_EQ(TfTables::Build(*point).hi(), 100.5);
}

}  // namespace
}  // namespace voltree::render
