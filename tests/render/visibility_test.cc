// Visibility estimation: the summed-area table (CPU and both GPU methods) against a
// brute-force sum, GPU ν against CPU ν, an opaque slab hiding what lies behind it, the
// front-fraction and reuse settings, the effect of ν on the LOD cut, and ν on demand
// (VisibilityField) against the per-box estimate, node for node and cut for cut.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "render/camera.h"
#include "render/lod.h"
#include "render/visibility.h"
#include "render_test_util.h"
#include "storage/errors.h"
#include "storage/lazy_errors.h"

namespace voltree::render {
namespace {

TEST(Sat, CpuEqualsBruteForce) {
  std::mt19937 rng(7);
  for (auto [w, h] : {std::pair{1, 1}, {5, 3}, {37, 64}, {128, 128}}) {
    std::vector<uint32_t> v(static_cast<size_t>(w) * h), sat(v.size());
    for (auto& x : v) x = rng() % 5000;
    summed_area_table(v.data(), w, h, sat.data());
    for (int k = 0; k < 200; ++k) {
      int x0 = static_cast<int>(rng() % w), x1 = static_cast<int>(rng() % w), y0 = static_cast<int>(rng() % h),
          y1 = static_cast<int>(rng() % h);
      if (x0 > x1) std::swap(x0, x1);
      if (y0 > y1) std::swap(y0, y1);
      ++x1, ++y1;
      uint64_t brute = 0;
      for (int y = y0; y < y1; ++y) {
        for (int x = x0; x < x1; ++x) brute += v[static_cast<size_t>(y) * w + x];
      }
      ASSERT_EQ(sat_rect_sum(sat.data(), w, x0, y0, x1, y1), brute);
    }
  }
}

TEST(Sat, RectSumsAreExactWhenTheTableWraps) {
  const int w = 64, h = 64;
  std::vector<uint32_t> v(w * h, 1u << 22), sat(v.size());  // total 2^34: the table wraps
  summed_area_table(v.data(), w, h, sat.data());
  EXPECT_EQ(sat_rect_sum(sat.data(), w, 10, 10, 18, 18), 64u << 22);
}

TEST(Sat, GpuMethodsEqualBruteForce) {
  ASSERT_NE(testing::context(), nullptr);
  auto gpu = GpuVisibility::Create(*testing::context());
  ASSERT_TRUE(gpu.ok()) << gpu.status().ToString();
  std::mt19937 rng(11);
  for (auto [w, h] : {std::pair{1, 1}, {7, 5}, {100, 33}, {128, 128}}) {
    std::vector<uint32_t> v(static_cast<size_t>(w) * h), ref(v.size());
    for (auto& x : v) x = rng();  // full 32-bit values: wrapping arithmetic everywhere
    summed_area_table(v.data(), w, h, ref.data());
    for (SatMethod m : {SatMethod::kDoubling, SatMethod::kRowScan}) {
      SCOPED_TRACE(std::string(sat_method_name(m)) + " " + std::to_string(w) + "x" + std::to_string(h));
      auto got = (*gpu)->sat_of(v, w, h, m);
      ASSERT_TRUE(got.ok()) << got.status().ToString();
      EXPECT_EQ(*got, ref);
    }
  }
}

// A 64^3 volume (unit spacing) with an opaque slab across x, y at z in [24, 40).
OpacityVolume slab_volume(float kappa_slab) {
  OpacityVolume v;
  v.level = 0;
  v.dims = {32, 32, 32};
  v.voxel_size = {2, 2, 2};
  v.extent = {64, 64, 64};
  v.kappa.assign(v.dims.count(), 0.0f);
  for (int64_t z = 12; z < 20; ++z) {
    for (int64_t i = 0; i < 32 * 32; ++i) v.kappa[z * 32 * 32 + i] = kappa_slab;
  }
  return v;
}

// Looking down the z axis from above: elevation 90 puts the eye at +z.
Camera top_camera(int size = 64) { return Camera::Orbit(View{0, 89.9, 1}, {64, 64, 64}, size, size); }

TEST(Visibility, BlockBehindAnOpaqueSlabIsHidden) {
  const OpacityVolume v = slab_volume(5.0f);
  const Camera camera = top_camera();
  // In front (above the slab, near the eye), behind (below it).
  const std::vector<VisibilityBox> boxes{{{16, 16, 48}, {48, 48, 60}}, {{16, 16, 2}, {48, 48, 12}}};
  CpuVisibility cpu;
  std::vector<float> nu;
  cpu.estimate(camera, v, boxes, VisibilityOptions{}, &nu);
  ASSERT_EQ(nu.size(), 2u);
  EXPECT_NEAR(nu[0], 1.0, 1e-3);
  EXPECT_NEAR(nu[1], 0.0, 1e-3);

  auto gpu = GpuVisibility::Create(*testing::context());
  ASSERT_TRUE(gpu.ok()) << gpu.status().ToString();
  std::vector<float> g;
  ASSERT_TRUE((*gpu)->estimate(camera, v, boxes, VisibilityOptions{}, &g).ok());
  EXPECT_NEAR(g[0], 1.0, 1e-3);
  EXPECT_NEAR(g[1], 0.0, 1e-3);
}

// A translucent, varying 48x40x48 volume, and boxes of 12x10x8 at every depth.
OpacityVolume translucent_volume(unsigned seed) {
  OpacityVolume v;
  v.level = 0;
  v.dims = {24, 20, 16};
  v.voxel_size = {2, 2, 3};
  v.extent = {48, 40, 48};
  v.kappa.resize(v.dims.count());
  std::mt19937 rng(seed);
  for (auto& k : v.kappa) k = static_cast<float>(rng() % 1000) * 1e-4f;
  return v;
}
std::vector<VisibilityBox> grid_boxes() {
  std::vector<VisibilityBox> boxes;
  for (int z = 0; z < 48; z += 8) {
    for (int y = 0; y < 40; y += 10) {
      for (int x = 0; x < 48; x += 12) {
        boxes.push_back({{double(x), double(y), double(z)}, {x + 12.0, y + 10.0, z + 8.0}});
      }
    }
  }
  return boxes;
}

TEST(Visibility, GpuEqualsCpu) {
  const OpacityVolume v = translucent_volume(3);
  const std::vector<VisibilityBox> boxes = grid_boxes();
  auto gpu = GpuVisibility::Create(*testing::context());
  ASSERT_TRUE(gpu.ok()) << gpu.status().ToString();
  for (const View& view : {View{30, 15, 1}, View{200, -40, 1.5}}) {
    const Camera camera = Camera::Orbit(view, v.extent, 96, 80);
    for (SatMethod m : {SatMethod::kRowScan, SatMethod::kDoubling}) {
      VisibilityOptions o;
      o.sat = m;
      o.slices_per_group = 3;
      CpuVisibility cpu;
      std::vector<float> a, b;
      cpu.estimate(camera, v, boxes, o, &a);
      ASSERT_TRUE((*gpu)->estimate(camera, v, boxes, o, &b).ok());
      ASSERT_EQ(a.size(), b.size());
      double max_diff = 0, spread = 0;
      for (size_t i = 0; i < a.size(); ++i) {
        max_diff = std::max(max_diff, std::abs(double(a[i]) - b[i]));
        spread = std::max(spread, 1.0 - a[i]);
      }
      EXPECT_LT(max_diff, 0.01) << view.ToString();
      EXPECT_GT(spread, 0.3);  // the volume does hide something
      auto acc = (*gpu)->read_accumulated();
      ASSERT_TRUE(acc.ok());
      double max_alpha_diff = 0;
      for (size_t i = 0; i < acc->size(); ++i) {
        max_alpha_diff = std::max(max_alpha_diff, std::abs(double((*acc)[i]) - cpu.accumulated()[i]));
      }
      EXPECT_LT(max_alpha_diff, 0.01);
    }
  }
}

// The default estimate takes the view's pixels in tiles (max_resolution): the plan's image
// is the view's over the factor, rounded up, each block's rectangle rounded out to tiles;
// GPU and CPU still agree; ν stays close to the full-resolution one; the slab still hides.
TEST(Visibility, TiledEstimate) {
  const OpacityVolume v = translucent_volume(5);
  const std::vector<VisibilityBox> boxes = grid_boxes();
  const Camera camera = Camera::Orbit(View{30, 15, 1}, v.extent, 402, 320);
  VisibilityOptions tiled;
  tiled.max_resolution = 100;  // factor ceil(402 / 100) = 5: 81 x 64 rays
  VisibilityOptions full;
  full.max_resolution = 0;
  const VisibilityPlan p = make_visibility_plan(camera, v, boxes, tiled);
  EXPECT_EQ(p.factor, 5);
  EXPECT_EQ(p.width, 81);
  EXPECT_EQ(p.height, 64);
  const VisibilityPlan q = make_visibility_plan(camera, v, boxes, full);
  EXPECT_EQ(q.factor, 1);
  EXPECT_EQ(q.width, 402);
  for (size_t i = 0; i < boxes.size(); ++i) {
    const Camera::Rect& a = q.rect[i];
    const Camera::Rect& b = p.rect[i];
    if (a.empty()) continue;
    // The tiles cover the rectangle, and no more than the tiles it touches.
    EXPECT_LE(b.x0 * 5, a.x0);
    EXPECT_GT((b.x0 + 1) * 5, a.x0);
    EXPECT_GE(b.x1 * 5, a.x1);
    EXPECT_LT((b.x1 - 1) * 5, a.x1);
    EXPECT_LE(b.y0 * 5, a.y0);
    EXPECT_GE(b.y1 * 5, a.y1);
  }

  CpuVisibility cpu;
  std::vector<float> c_tiled, c_full, g_tiled;
  cpu.estimate(camera, v, boxes, tiled, &c_tiled);
  cpu.estimate(camera, v, boxes, full, &c_full);
  auto gpu = GpuVisibility::Create(*testing::context());
  ASSERT_TRUE(gpu.ok()) << gpu.status().ToString();
  ASSERT_TRUE((*gpu)->estimate(camera, v, boxes, tiled, &g_tiled).ok());
  auto acc = (*gpu)->read_accumulated();
  ASSERT_TRUE(acc.ok());
  ASSERT_EQ(acc->size(), static_cast<size_t>(81 * 64));
  ASSERT_EQ(cpu.accumulated().size(), static_cast<size_t>(402 * 320));  // the last: full
  double max_gpu_cpu = 0, sum_tiled_full = 0, spread = 0;
  for (size_t i = 0; i < boxes.size(); ++i) {
    max_gpu_cpu = std::max(max_gpu_cpu, std::abs(double(g_tiled[i]) - c_tiled[i]));
    sum_tiled_full += std::abs(double(c_tiled[i]) - c_full[i]);
    spread = std::max(spread, 1.0 - c_full[i]);
  }
  EXPECT_LT(max_gpu_cpu, 0.01);
  EXPECT_GT(spread, 0.3);
  // A smooth opacity image: coarser rays move the area means little.
  EXPECT_LT(sum_tiled_full / boxes.size(), 0.02);

  const OpacityVolume slab = slab_volume(5.0f);
  const std::vector<VisibilityBox> two{{{16, 16, 48}, {48, 48, 60}}, {{16, 16, 2}, {48, 48, 12}}};
  std::vector<float> nu;
  ASSERT_TRUE((*gpu)->estimate(top_camera(512), slab, two, VisibilityOptions{}, &nu).ok());
  EXPECT_NEAR(nu[0], 1.0, 1e-3);
  EXPECT_NEAR(nu[1], 0.0, 1e-3);
}

TEST(Visibility, FrontFractionKeepsTheBackBlocks) {
  const OpacityVolume v = slab_volume(5.0f);
  const Camera camera = top_camera();
  const std::vector<VisibilityBox> boxes{{{16, 16, 48}, {48, 48, 60}}, {{16, 16, 2}, {48, 48, 12}}};
  VisibilityOptions o;
  o.front_fraction = 0.2;  // only the slices above the slab
  CpuVisibility cpu;
  std::vector<float> nu{0.25f, 0.75f};
  cpu.estimate(camera, v, boxes, o, &nu);
  EXPECT_NEAR(nu[0], 1.0, 1e-3);
  EXPECT_EQ(nu[1], 0.75f);  // behind the front part: kept
  std::vector<float> fresh;
  cpu.estimate(camera, v, boxes, o, &fresh);
  EXPECT_NEAR(fresh[1], 1.0, 1e-3);  // no earlier value: the last table (nothing opaque yet)
}

TEST(Visibility, ReuseWhileTheViewTurnsLittle) {
  VisibilityCache cache(5.0);
  const Vec3 extent{64, 64, 64};
  const Camera a = Camera::Orbit(View{30, 15, 1}, extent, 64, 64);
  const Vec3 d = {a.eye().x - a.target().x, a.eye().y - a.target().y, a.eye().z - a.target().z};
  const double fit = std::sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
  EXPECT_TRUE(cache.needs_update(a, fit));
  cache.updated(a);
  EXPECT_FALSE(cache.needs_update(a, fit));
  EXPECT_FALSE(cache.needs_update(Camera::Orbit(View{33, 15, 1}, extent, 64, 64), fit));
  EXPECT_TRUE(cache.needs_update(Camera::Orbit(View{36, 15, 1}, extent, 64, 64), fit));
  // Zoomed in 4x: the threshold shrinks to 1.25 degrees.
  EXPECT_TRUE(cache.needs_update(Camera::Orbit(View{33, 15, 4}, extent, 64, 64), fit));
  EXPECT_TRUE(cache.needs_update(Camera::Orbit(View{30, 15, 1}, extent, 32, 64), fit));
  cache.invalidate();
  EXPECT_TRUE(cache.needs_update(a, fit));
}

TEST(Visibility, OpacityVolumeFromBlocks) {
  testing::MemoryVolume mv({40, 36, 20}, {8, 8, 8}, DataType::kU8, {1, 1, 2},
                           [](int64_t x, int64_t, int64_t) { return x < 20 ? 0.0 : 200.0; });
  auto tf = TransferFunction::Load("mri");
  ASSERT_TRUE(tf.ok());
  const int level = mv.layout().levels() - 2;
  auto v = make_opacity_volume(mv.layout(), {1, 1, 2}, level, mv.level(level), *tf);
  ASSERT_TRUE(v.ok()) << v.status().ToString();
  EXPECT_EQ(v->dims, mv.layout().level_dims(level));
  EXPECT_EQ(v->kappa[0], 0.0f);
  EXPECT_GT(v->kappa[v->dims.x - 1], 0.0f);
  auto missing = make_opacity_volume(mv.layout(), {1, 1, 2}, level, {}, *tf);
  EXPECT_FALSE(missing.ok());
}

// The effect on the cut: a volume that is opaque near the eye and detailed everywhere. With
// ν the budget goes to the front; without it, evenly.
TEST(Visibility, VisibilityShiftsTheBudgetToTheFront) {
  testing::TempDir dir;
  // Noise in u8, opaque under "mri" above ~100: the whole volume is dense.
  const std::string raw = dir.path + "/n.raw";
  auto r = testing::run_voltree("synth noise --dims 128x128x128 -q -o " + raw);
  ASSERT_EQ(r.code, 0) << r.err;
  const std::string store_path = dir.path + "/n.voltree";
  r = testing::run_voltree("import " + raw + " --dims 128x128x128 --type u8 --block 16 -o " + store_path);
  ASSERT_EQ(r.code, 0) << r.err;
  auto store = Store::Open(store_path);
  ASSERT_TRUE(store.ok());
  auto model = ErrorModel::Load(**store);
  ASSERT_TRUE(model.ok());
  auto tf = TransferFunction::Load("mri");
  ASSERT_TRUE(tf.ok());
  const Layout& layout = (*store)->layout();
  const Vec3 spacing = (*store)->meta().spacing;
  auto sel = LodSelector::Create(*model, layout, spacing);
  ASSERT_TRUE(sel.ok());
  sel->set_transfer_function(*tf);
  sel->set_errors(model->compute(*tf, ErrorMetric::kImage));
  const Vec3 extent{128 * spacing.x, 128 * spacing.y, 128 * spacing.z};
  const Camera camera = Camera::Orbit(View{0, 89.9, 1}, extent, 96, 96);  // from +z

  const int level = default_visibility_level(layout, 32 * 32 * 32);
  std::unique_ptr<BlockSource> source = make_local_block_source(**store, size_t{64} << 20);
  auto lease = source->acquire(layout.level_nodes(level));
  ASSERT_TRUE(lease.ok());
  ASSERT_TRUE((*lease)->wait_all(std::chrono::seconds(60)).ok());
  auto vol = make_opacity_volume(layout, spacing, level, (*lease)->ready(), *tf);
  ASSERT_TRUE(vol.ok()) << vol.status().ToString();
  std::vector<VisibilityBox> boxes(sel->node_count());
  for (int64_t i = 0; i < sel->node_count(); ++i) sel->physical_box(i, &boxes[i].lo, &boxes[i].hi);
  CpuVisibility cpu;
  std::vector<float> nu;
  cpu.estimate(Camera::Orbit(View{0, 89.9, 1}, extent, 64, 64), *vol, boxes, VisibilityOptions{}, &nu);

  const int64_t budget = 120;
  const LodCut with = sel->select(camera, LodMetric::kImage, nu.data(), budget);
  const LodCut without = sel->select(camera, LodMetric::kImage, nullptr, budget);
  // Budget share of the front half (z above the middle), weighted by resolution: count
  // leaf voxels' worth of detail as blocks per unit volume, i.e. just count blocks.
  auto front_blocks = [&](const LodCut& c) {
    int64_t n = 0;
    for (NodeId id : c.nodes) {
      const Box3 w = layout.world_box(id);
      if (w.lo.z + w.hi.z > 128) ++n;
    }
    return n;
  };
  EXPECT_GT(front_blocks(with), front_blocks(without))
      << "with " << with.nodes.size() << " blocks, without " << without.nodes.size();
  double front_nu = 0, back_nu = 0;
  for (int64_t i = 0; i < sel->node_count(); ++i) {
    if (sel->node(i).level() != layout.leaf_level()) continue;
    (boxes[i].lo.z > extent.z / 2 ? front_nu : back_nu) += nu[i];
  }
  EXPECT_GT(front_nu, back_nu);
}

// ν on demand (issue 21): the field keeps the tables of an estimate and evaluates a box when
// asked; on each backend it gives every node of a store the bits the per-box estimate gives
// it, so the selection makes the same cut; its memory is the tables', whatever the node count.
struct FieldStore {
  std::string name;
  std::unique_ptr<Store> store;
  std::unique_ptr<ErrorModel> model;  // store-backed, as the frame pipeline opens it
};
std::vector<FieldStore>& field_stores() {
  static testing::TempDir dir;
  static std::vector<FieldStore> all = [] {
    std::vector<std::pair<std::string, std::string>> paths{{"ct32", testing::ct_store()}};
    const std::string rm = dir.path + "/rm.voltree";
    auto r = testing::run_voltree("import synth:rm:96x80x64 --block 16 -q -o " + rm);
    EXPECT_EQ(r.code, 0) << r.err;
    if (r.code == 0) paths.push_back({"rm", rm});
    std::vector<FieldStore> out;
    for (auto& [name, path] : paths) {
      auto s = Store::Open(path);
      EXPECT_TRUE(s.ok()) << name << ": " << s.status().ToString();
      if (!s.ok()) continue;
      auto m = ErrorModel::Open(**s);
      EXPECT_TRUE(m.ok()) << name << ": " << m.status().ToString();
      if (!m.ok()) continue;
      out.push_back({name, std::move(*s), std::make_unique<ErrorModel>(std::move(*m))});
    }
    return out;
  }();
  return all;
}

Result<OpacityVolume> level_opacity(const Store& store, const TfTables& tables) {
  const Layout& layout = store.layout();
  const int level = default_visibility_level(layout);
  std::unique_ptr<BlockSource> source = make_local_block_source(store, size_t{64} << 20);
  ASSIGN_OR_RETURN(std::unique_ptr<Lease> lease, source->acquire(layout.level_nodes(level)));
  RETURN_IF_ERROR(lease->wait_all(std::chrono::seconds(60)));
  return make_opacity_volume(layout, store.meta().spacing, level, lease->ready(), tables);
}

TEST(VisibilityField, OnDemandNuIsThePerBoxNuForEveryNodeAndTheCutIsTheSame) {
  ASSERT_EQ(field_stores().size(), 2u);
  auto gpu = GpuVisibility::Create(*testing::context());
  ASSERT_TRUE(gpu.ok()) << gpu.status().ToString();
  for (FieldStore& c : field_stores()) {
    const Layout& layout = c.store->layout();
    const Vec3 sp = c.store->meta().spacing;
    const Vec3 extent{layout.dims().x * sp.x, layout.dims().y * sp.y, layout.dims().z * sp.z};
    // Each store under a TF that shows something of it (the CT's bone, the rm's plateaus).
    auto named = TransferFunction::Load(c.name == "ct32" ? "ct-bone" : "mri");
    ASSERT_TRUE(named.ok());
    const TransferFunction stored = named->in_stored_units(c.store->meta().scale_slope, c.store->meta().scale_inter);
    const TfTables tables = TfTables::Build(stored);
    auto vol = level_opacity(*c.store, tables);
    ASSERT_TRUE(vol.ok()) << vol.status().ToString();
    auto sel = LodSelector::Create(*c.model, layout, sp);
    ASSERT_TRUE(sel.ok());
    sel->set_transfer_function(tables);
    LazyErrors lazy(*c.model);
    lazy.set_metric(ErrorMetric::kMse);
    lazy.set_transfer_function(tables);
    sel->set_lazy_errors(&lazy);
    const int64_t n = sel->node_count();
    std::vector<VisibilityBox> boxes(n);
    for (int64_t i = 0; i < n; ++i) sel->physical_box(i, &boxes[i].lo, &boxes[i].hi);
    VisibilityOptions tiled, full, fine;
    full.max_resolution = 0;
    fine.slices_per_group = 2;
    fine.slice_spacing = 0.5;
    int64_t hidden = 0;
    for (const View& view : {View{30, 15, 1}, View{200, -40, 1.5}, View{90, 80, 3}}) {
      for (const VisibilityOptions* o : {&tiled, &full, &fine}) {
        SCOPED_TRACE(c.name + " " + view.ToString() + " max_resolution " + std::to_string(o->max_resolution));
        const Camera camera = Camera::Orbit(view, extent, 200, 150);
        std::vector<float> per_box_gpu, per_box_cpu;
        ASSERT_TRUE((*gpu)->estimate(camera, *vol, boxes, *o, &per_box_gpu).ok());
        VisibilityField gpu_field, cpu_field;
        ASSERT_TRUE((*gpu)->estimate(camera, *vol, *o, &gpu_field).ok());
        CpuVisibility cpu;
        cpu.estimate(camera, *vol, boxes, *o, &per_box_cpu);
        cpu.estimate(camera, *vol, *o, &cpu_field);
        int64_t wrong_gpu = 0, wrong_cpu = 0;
        for (int64_t i = 0; i < n; ++i) {
          if (gpu_field.nu(boxes[i].lo, boxes[i].hi) != per_box_gpu[i]) ++wrong_gpu;
          if (cpu_field.nu(boxes[i].lo, boxes[i].hi) != per_box_cpu[i]) ++wrong_cpu;
          if (per_box_gpu[i] < 0.9f) ++hidden;
        }
        EXPECT_EQ(wrong_gpu, 0) << "of " << n;
        EXPECT_EQ(wrong_cpu, 0) << "of " << n;
        // The tables, whatever the node count: one per group of the plan's image.
        const VisibilityPlan& p = gpu_field.plan();
        EXPECT_EQ(gpu_field.memory_bytes(), int64_t{4} * p.groups * p.width * p.height);
        if (o == &tiled) {
          EXPECT_LE(std::max(p.width, p.height), 128);
        }
        for (int64_t budget : {int64_t{20}, int64_t{120}, int64_t{0}}) {
          const LodCut a = sel->select(camera, LodMetric::kMse, per_box_gpu.data(), budget);
          const LodCut b = sel->select(camera, reading_preset(LodMetric::kMse), gpu_field, budget);
          EXPECT_EQ(a.nodes, b.nodes) << "budget " << budget;
          EXPECT_EQ(a.refinements, b.refinements);
        }
      }
    }
    EXPECT_GT(hidden, 0) << c.name << ": the views hide something";
  }
}

// front_fraction < 1 (the viewer while it moves): a box beyond the composited part takes the
// previous estimate's ν, the per-box estimate's kept value when that estimate was a full
// one; with no previous estimate, the last table's; at most one estimate back is held.
TEST(VisibilityField, AFrontPartTakesThePreviousEstimateBehindIt) {
  const OpacityVolume v = translucent_volume(9);
  const std::vector<VisibilityBox> boxes = grid_boxes();
  auto gpu = GpuVisibility::Create(*testing::context());
  ASSERT_TRUE(gpu.ok()) << gpu.status().ToString();
  const Camera a = Camera::Orbit(View{30, 15, 1}, v.extent, 96, 80);
  const Camera b = Camera::Orbit(View{36, 18, 1}, v.extent, 96, 80);
  const Camera c = Camera::Orbit(View{42, 21, 1}, v.extent, 96, 80);
  VisibilityOptions whole, front;
  front.front_fraction = 0.4;
  front.slices_per_group = 3;
  whole.slices_per_group = 3;

  std::vector<float> per_box;
  VisibilityField field;
  ASSERT_TRUE((*gpu)->estimate(a, v, boxes, whole, &per_box).ok());
  ASSERT_TRUE((*gpu)->estimate(a, v, whole, &field).ok());
  EXPECT_FALSE(field.has_previous());
  ASSERT_TRUE((*gpu)->estimate(b, v, boxes, front, &per_box).ok());  // keeps a's behind
  ASSERT_TRUE((*gpu)->estimate(b, v, front, &field).ok());
  EXPECT_TRUE(field.has_previous());
  const VisibilityPlan pb = make_visibility_plan(b, v, boxes, front);
  int behind = 0;
  for (size_t i = 0; i < boxes.size(); ++i) {
    behind += pb.behind[i];
    EXPECT_EQ(field.nu(boxes[i].lo, boxes[i].hi), per_box[i]) << "box " << i;
  }
  EXPECT_GT(behind, 0);
  EXPECT_LT(behind, static_cast<int>(boxes.size()));

  // No previous estimate: the last table's, as the per-box estimate with no earlier ν.
  VisibilityField fresh;
  std::vector<float> fresh_box;
  ASSERT_TRUE((*gpu)->estimate(b, v, boxes, front, &fresh_box).ok());
  ASSERT_TRUE((*gpu)->estimate(b, v, front, &fresh).ok());
  EXPECT_FALSE(fresh.has_previous());
  for (size_t i = 0; i < boxes.size(); ++i) EXPECT_EQ(fresh.nu(boxes[i].lo, boxes[i].hi), fresh_box[i]);

  // A second front part: one estimate back (b's, itself evaluated without a's), two tables'
  // worth of memory at most.
  const int64_t one = fresh.memory_bytes();
  ASSERT_TRUE((*gpu)->estimate(c, v, front, &field).ok());
  const VisibilityPlan pc = make_visibility_plan(c, v, boxes, front);
  for (size_t i = 0; i < boxes.size(); ++i) {
    if (pc.behind[i]) {
      EXPECT_EQ(field.nu(boxes[i].lo, boxes[i].hi), fresh.nu(boxes[i].lo, boxes[i].hi)) << "box " << i;
    }
  }
  EXPECT_LE(field.memory_bytes(), 2 * one + 4 * 96 * 80);
  field.clear();
  EXPECT_FALSE(field.valid());
  EXPECT_EQ(field.memory_bytes(), 0);
}

}  // namespace
}  // namespace voltree::render
