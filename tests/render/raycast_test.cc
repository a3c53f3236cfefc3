// The ray caster on real GL: block-by-block drawing against the single-texture reference,
// opacity correction across levels, crack-free mixed cuts, the brick pool's uploads.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>

#include "render/image_metrics.h"
#include "render/renderer.h"
#include "render/visibility_order.h"
#include "render_test_util.h"

namespace voltree::render {
namespace {

using testing::MemoryVolume;

constexpr int kSize = 128;

// A volume with structure at several scales: two overlapping balls of different density
// with a shell, a soft blob, a gradient and noise.
double structured(int64_t x, int64_t y, int64_t z) {
  auto ball = [](double dx, double dy, double dz, double r) {
    return std::sqrt(dx * dx + dy * dy + dz * dz) - r;
  };
  double v = 200.0 * std::sin(0.21 * x) * std::cos(0.17 * y) + 3.0 * z;
  const double d1 = ball(x - 30.0, y - 28.0, z - 22.0, 17.0);
  const double d2 = ball(x - 47.0, y - 34.0, z - 26.0, 11.0);
  if (d1 < 0) v = 900 + 40 * std::sin(0.9 * x + 0.7 * z);
  if (std::fabs(d1) < 2.0) v = 1600;
  if (d2 < 0) v = 1300;
  v += static_cast<double>((x * 73856093 ^ y * 19349663 ^ z * 83492791) % 97) - 48.0;
  return v;
}

TransferFunction test_tf() {
  auto tf = TransferFunction::FromPoints(
      {{-400, 0.1, 0.2, 0.8}, {600, 0.9, 0.5, 0.2}, {1100, 0.95, 0.9, 0.7}, {1700, 1, 1, 1}},
      {{-400, 0.0, 0.5, 0}, {300, 0.0, 0.5, 0}, {800, 0.15, 0.5, 0}, {1200, 0.5, 0.5, 0},
       {1700, 0.9, 0.5, 0}});
  EXPECT_TRUE(tf.ok()) << tf.status().ToString();
  return *tf;
}

std::unique_ptr<Renderer> make_renderer(const VolumeGeometry& g, RenderOptions o = {}) {
  GlContext* ctx = testing::context();
  if (!ctx) return nullptr;
  auto r = Renderer::Create(*ctx, g, o);
  EXPECT_TRUE(r.ok()) << r.status().ToString();
  return r.ok() ? std::move(r).value() : nullptr;
}

// Fraction of pixels with opacity above a threshold: proof that a picture is not empty.
double covered(const std::vector<float>& rgba, float min_alpha) {
  size_t n = 0;
  for (size_t i = 3; i < rgba.size(); i += 4) n += rgba[i] > min_alpha;
  return static_cast<double>(n) / (rgba.size() / 4);
}

struct Case {
  View view;
  bool shading;
  int batch;
};

TEST(RayCast, BlockByBlockEqualsSingleTexture) {
  MemoryVolume vol({70, 61, 45}, {16, 16, 16}, DataType::kI16, {1.0, 0.9, 1.6}, structured);
  auto r = make_renderer(vol.geometry());
  ASSERT_TRUE(r);
  ASSERT_TRUE(r->set_transfer_function(test_tf()).ok());
  const int leaf = vol.layout().leaf_level();
  std::vector<BlockView> leaves = vol.level(leaf);
  ASSERT_GT(leaves.size(), 40u);
  auto single = Renderer::assemble_single_volume(vol.geometry(), leaves);
  ASSERT_TRUE(single.ok()) << single.status().ToString();
  ASSERT_TRUE(r->set_single_volume(single->data()).ok());

  const Case cases[] = {{{30, 15, 1}, false, 64}, {{-120, 40, 1.3}, true, 64},
                        {{200, -60, 1}, false, 1}, {{75, 5, 2.5}, true, 0},
                        {{0, 89.5, 1}, false, 16}};
  for (const Case& c : cases) {
    SCOPED_TRACE(c.view.ToString());
    r->set_shading(c.shading);
    r->set_batch(c.batch);
    const Camera cam = Camera::Orbit(c.view, vol.geometry().extent(), kSize, kSize);
    auto ref = r->draw_single(cam);
    ASSERT_TRUE(ref.ok()) << ref.status().ToString();
    auto ref_img = r->read_image();
    auto ref_rgba = r->read_rgba();
    ASSERT_TRUE(ref_img.ok() && ref_rgba.ok());
    EXPECT_GT(covered(*ref_rgba, 0.2f), 0.05) << "the reference image is nearly empty";

    std::vector<BlockView> shuffled = leaves;
    std::shuffle(shuffled.begin(), shuffled.end(), std::mt19937(7));
    auto f = r->draw(cam, shuffled);
    ASSERT_TRUE(f.ok()) << f.status().ToString();
    EXPECT_EQ(f->blocks, static_cast<int>(leaves.size()));
    auto img = r->read_image();
    ASSERT_TRUE(img.ok());
    auto d = delta_e(*ref_img, *img);
    ASSERT_TRUE(d.ok());
    const std::string name = "single_vs_blocks_" + std::to_string(&c - cases);
    testing::save_for_inspection(name + "_ref", *ref_img);
    testing::save_for_inspection(name + "_blocks", *img);
    testing::save_for_inspection(name + "_diff", delta_e_image(*d));
    EXPECT_LE(d->pct_ge_6, 0.1) << "mean " << d->mean << " max " << d->max;
    EXPECT_LT(d->mean, 0.5);
  }
}

// 8-bit volumes are filtered as exactly as 16-bit ones: the same data as u8 and as u16
// (v * 257, the TF scaled alike) draw the same image. Before u8 was stored as GL_R8,
// llvmpipe filtered it in 8 bits (mean ΔE 0.2-0.7 against an exact ray caster).
TEST(RayCast, U8IsFilteredAsExactlyAsU16) {
  auto smooth = [](int64_t x, int64_t y, int64_t z) {
    const double r = std::sqrt((x - 40.0) * (x - 40.0) + (y - 36.0) * (y - 36.0) +
                               (z - 30.0) * (z - 30.0));
    return std::clamp(std::round(250.0 - 6.5 * r + 12.0 * std::sin(0.3 * x)), 0.0, 255.0);
  };
  MemoryVolume u8({80, 72, 60}, {16, 16, 16}, DataType::kU8, {1, 1, 1}, smooth);
  MemoryVolume u16({80, 72, 60}, {16, 16, 16}, DataType::kU16, {1, 1, 1},
                   [&](int64_t x, int64_t y, int64_t z) { return 257.0 * smooth(x, y, z); });
  // A steep TF: an iso-like shell, where 1/255 of filtering error is a visible colour step.
  auto tf_scaled = [](double k) {
    auto tf = TransferFunction::FromPoints(
        {{0, 0.1, 0.1, 0.6}, {k * 120, 0.9, 0.4, 0.1}, {k * 128, 1, 1, 0.9}, {k * 255, 1, 1, 1}},
        {{0, 0, 0.5, 0}, {k * 118, 0, 0.5, 0}, {k * 124, 0.6, 0.5, 0}, {k * 255, 0.8, 0.5, 0}});
    EXPECT_TRUE(tf.ok()) << tf.status().ToString();
    return *tf;
  };
  std::vector<Image> images;
  for (auto* vol : {&u8, &u16}) {
    auto r = make_renderer(vol->geometry());
    ASSERT_TRUE(r);
    ASSERT_TRUE(r->set_transfer_function(tf_scaled(vol == &u8 ? 1 : 257)).ok());
    r->set_shading(true);
    const Camera cam = Camera::Orbit({35, 20, 1.4}, vol->geometry().extent(), kSize, kSize);
    auto f = r->draw(cam, vol->level(vol->layout().leaf_level()));
    ASSERT_TRUE(f.ok()) << f.status().ToString();
    auto img = r->read_image();
    ASSERT_TRUE(img.ok());
    images.push_back(*img);
  }
  auto d = delta_e(images[0], images[1]);
  ASSERT_TRUE(d.ok());
  testing::save_for_inspection("u8_vs_u16_u8", images[0]);
  testing::save_for_inspection("u8_vs_u16_u16", images[1]);
  std::printf("u8 against u16: mean ΔE %.4f, max %.3f, %.3f%% >= 6\n", d->mean, d->max,
              d->pct_ge_6);
  EXPECT_LT(d->mean, 0.01);
  EXPECT_LT(d->max, 1.0);
}

TEST(RayCast, OpacityCorrectionKeepsHomogeneousOpacityAtEveryLevel) {
  MemoryVolume vol({64, 64, 64}, {16, 16, 16}, DataType::kU8, {1, 1, 1},
                   [](int64_t, int64_t, int64_t) { return 100.0; });
  auto tf = TransferFunction::FromPoints({{0, 1, 1, 1}, {255, 1, 1, 1}},
                                         {{0, 0.03, 0.5, 0}, {255, 0.03, 0.5, 0}});
  ASSERT_TRUE(tf.ok());
  auto r = make_renderer(vol.geometry());
  ASSERT_TRUE(r);
  ASSERT_TRUE(r->set_transfer_function(*tf, 0, 255).ok());
  ASSERT_EQ(vol.layout().levels(), 3);
  const Camera cam = Camera::Orbit({35, 25, 1}, vol.geometry().extent(), kSize, kSize);

  std::vector<std::vector<float>> alpha_by_level;
  for (int level = vol.layout().leaf_level(); level >= 0; --level) {
    auto f = r->draw(cam, vol.level(level));
    ASSERT_TRUE(f.ok()) << f.status().ToString();
    auto rgba = r->read_rgba();
    ASSERT_TRUE(rgba.ok());
    alpha_by_level.push_back(*rgba);
  }
  // The centre ray crosses the cube through its centre: alpha = 1 - (1 - a)^(L / 1).
  const auto& full = alpha_by_level[0];
  const size_t centre = 4 * (static_cast<size_t>(kSize / 2) * kSize + kSize / 2) + 3;
  const Vec3 c{32, 32, 32};
  Vec3 dir{c.x - cam.eye().x, c.y - cam.eye().y, c.z - cam.eye().z};
  const double n = std::sqrt(dir.x * dir.x + dir.y * dir.y + dir.z * dir.z);
  double t0 = -1e30, t1 = 1e30;
  for (int a = 0; a < 3; ++a) {
    const double d = dir[a] / n;
    double ta = (0 - cam.eye()[a]) / d, tb = (64 - cam.eye()[a]) / d;
    t0 = std::max(t0, std::min(ta, tb));
    t1 = std::min(t1, std::max(ta, tb));
  }
  const double expected = 1 - std::pow(1 - 0.03, t1 - t0);
  EXPECT_NEAR(full[centre], expected, 0.02) << "length " << (t1 - t0);

  for (size_t l = 1; l < alpha_by_level.size(); ++l) {
    double max_diff = 0;
    for (size_t i = 3; i < full.size(); i += 4)
      max_diff = std::max(max_diff, static_cast<double>(std::fabs(full[i] - alpha_by_level[l][i])));
    EXPECT_LT(max_diff, 0.01) << "level " << vol.layout().leaf_level() - static_cast<int>(l);
  }
  EXPECT_GT(covered(full, 0.5f), 0.2);
}

TEST(RayCast, MixedLevelCutHasNoCracks) {
  MemoryVolume vol({64, 64, 64}, {16, 16, 16}, DataType::kU8, {1, 1, 1.5},
                   [](int64_t, int64_t, int64_t) { return 180.0; });
  auto tf = TransferFunction::FromPoints({{0, 0.2, 0.6, 1}, {255, 0.2, 0.6, 1}},
                                         {{0, 0.02, 0.5, 0}, {255, 0.02, 0.5, 0}});
  ASSERT_TRUE(tf.ok());
  auto r = make_renderer(vol.geometry());
  ASSERT_TRUE(r);
  ASSERT_TRUE(r->set_transfer_function(*tf, 0, 255).ok());
  const Layout& lay = vol.layout();
  // Level 1, with two of its nodes refined to their leaves: faces between levels.
  std::vector<NodeId> cut;
  for (NodeId n : lay.level_nodes(1)) {
    if (Layout::octant(n) == 0 || Layout::octant(n) == 5) {
      NodeId kids[8];
      const int k = lay.children(n, kids);
      cut.insert(cut.end(), kids, kids + k);
    } else {
      cut.push_back(n);
    }
  }
  const Camera cam = Camera::Orbit({40, 30, 1.2}, vol.geometry().extent(), kSize, kSize);
  ASSERT_TRUE(r->draw(cam, vol.level(lay.leaf_level())).ok());
  auto full = r->read_rgba();
  ASSERT_TRUE(r->draw(cam, vol.views(cut)).ok());
  auto mixed = r->read_rgba();
  ASSERT_TRUE(full.ok() && mixed.ok());
  double max_diff = 0;
  for (size_t i = 0; i < full->size(); ++i)
    max_diff = std::max(max_diff, static_cast<double>(std::fabs((*full)[i] - (*mixed)[i])));
  EXPECT_LT(max_diff, 0.01);
  EXPECT_GT(covered(*full, 0.3f), 0.2);
}

TEST(RayCast, SmoothVolumeMixedCutIsCloseToFullResolution) {
  MemoryVolume vol({64, 64, 64}, {16, 16, 16}, DataType::kI16, {1, 1, 1},
                   [](int64_t x, int64_t y, int64_t z) {
                     return 700 + 500 * std::sin(0.05 * x) * std::cos(0.04 * y) + 4.0 * z;
                   });
  auto r = make_renderer(vol.geometry());
  ASSERT_TRUE(r);
  ASSERT_TRUE(r->set_transfer_function(test_tf()).ok());
  const Layout& lay = vol.layout();
  std::vector<NodeId> cut;
  for (NodeId n : lay.level_nodes(1)) {
    if (Layout::octant(n) % 3 == 0) {
      NodeId kids[8];
      cut.insert(cut.end(), kids, kids + lay.children(n, kids));
    } else {
      cut.push_back(n);
    }
  }
  const Camera cam = Camera::Orbit({60, 20, 1}, vol.geometry().extent(), kSize, kSize);
  ASSERT_TRUE(r->draw(cam, vol.level(lay.leaf_level())).ok());
  auto full = r->read_image();
  ASSERT_TRUE(r->draw(cam, vol.views(cut)).ok());
  auto mixed = r->read_image();
  ASSERT_TRUE(full.ok() && mixed.ok());
  EXPECT_LT(testing::pct_noticeable(*full, *mixed), 1.0);
}

TEST(RayCast, TransparentBlocksAreSkippedAndChangeNothing) {
  // Values below 300 are transparent in test_tf: a volume whose lower half is 0.
  MemoryVolume vol({64, 64, 64}, {16, 16, 16}, DataType::kI16, {1, 1, 1},
                   [](int64_t x, int64_t y, int64_t z) { return z < 30 ? 0.0 : 900.0 + x + y; });
  auto r = make_renderer(vol.geometry());
  ASSERT_TRUE(r);
  ASSERT_TRUE(r->set_transfer_function(test_tf()).ok());
  auto leaves = vol.level(vol.layout().leaf_level());
  const Camera cam = Camera::Orbit({20, 50, 1}, vol.geometry().extent(), kSize, kSize);
  auto f = r->draw(cam, leaves);
  ASSERT_TRUE(f.ok());
  // z blocks 0 (z < 16) are transparent; z block 1 (16..31, apron to 32) holds 900s.
  EXPECT_EQ(f->drawn, f->blocks - 16);
  auto img = r->read_image();
  auto single = Renderer::assemble_single_volume(vol.geometry(), leaves);
  ASSERT_TRUE(single.ok());
  ASSERT_TRUE(r->set_single_volume(single->data()).ok());
  ASSERT_TRUE(r->draw_single(cam).ok());
  auto ref = r->read_image();
  ASSERT_TRUE(img.ok() && ref.ok());
  EXPECT_LE(testing::pct_noticeable(*ref, *img), 0.1);
}

TEST(RayCast, SecondFrameUploadsNothing) {
  MemoryVolume vol({64, 64, 32}, {16, 16, 16}, DataType::kI16, {1, 1, 1}, structured);
  auto r = make_renderer(vol.geometry());
  ASSERT_TRUE(r);
  ASSERT_TRUE(r->set_transfer_function(test_tf()).ok());
  auto leaves = vol.level(vol.layout().leaf_level());
  const Camera a = Camera::Orbit({10, 10, 1}, vol.geometry().extent(), 64, 64);
  const Camera b = Camera::Orbit({80, 10, 1}, vol.geometry().extent(), 64, 64);
  auto f1 = r->draw(a, leaves);
  ASSERT_TRUE(f1.ok());
  EXPECT_EQ(f1->uploaded, static_cast<int>(leaves.size()));
  auto f2 = r->draw(b, leaves);
  ASSERT_TRUE(f2.ok());
  EXPECT_EQ(f2->uploaded, 0);
  // The parents' level: all new.
  auto f3 = r->draw(b, vol.level(1));
  ASSERT_TRUE(f3.ok());
  EXPECT_EQ(f3->uploaded, static_cast<int>(vol.layout().level_nodes(1).size()));
}

// A brick pool of a few slots (RenderOptions::pool_bytes) draws a larger cut in pool-sized
// passes, front to back, the compositing carried across them: the image of a pool that
// holds the cut, and the atlas never exceeds its budget. A cut in parts through
// begin_frame / draw_more gives the same image again.
TEST(RayCast, ABoundedBrickPoolDrawsAnyCutInPasses) {
  MemoryVolume vol({70, 61, 45}, {16, 16, 16}, DataType::kI16, {1.0, 0.9, 1.6}, structured);
  auto whole = make_renderer(vol.geometry());
  ASSERT_TRUE(whole);
  constexpr int64_t kBrickBytes = 18 * 18 * 18 * 2;  // 16^3 i16 with the apron, R16_SNORM
  RenderOptions small;
  small.pool_bytes = 7 * kBrickBytes + 100;
  auto bounded = make_renderer(vol.geometry(), small);
  ASSERT_TRUE(bounded);
  // 7 bricks' bytes: an atlas of whole rows and layers within them (2x2x1).
  EXPECT_EQ(bounded->pool_limit(), 4);
  ASSERT_TRUE(whole->set_transfer_function(test_tf()).ok());
  ASSERT_TRUE(bounded->set_transfer_function(test_tf()).ok());
  const std::vector<BlockView> leaves = vol.level(vol.layout().leaf_level());
  ASSERT_GT(leaves.size(), 40u);
  for (const View view : {View{30, 15, 1}, View{-120, 40, 1.3}}) {
    SCOPED_TRACE(view.ToString());
    const Camera cam = Camera::Orbit(view, vol.geometry().extent(), kSize, kSize);
    auto ref = whole->draw(cam, leaves);
    ASSERT_TRUE(ref.ok());
    EXPECT_EQ(ref->passes, 1);
    auto ref_img = whole->read_image();
    ASSERT_TRUE(ref_img.ok());

    auto f = bounded->draw(cam, leaves);
    ASSERT_TRUE(f.ok()) << f.status().ToString();
    ASSERT_LE(bounded->pool()->capacity(), 7);
    EXPECT_LE(bounded->pool()->atlas_dims().count() * 2, small.pool_bytes);
    EXPECT_EQ(f->passes, static_cast<int>((leaves.size() + 3) / 4));
    EXPECT_EQ(f->drawn, ref->drawn);
    auto img = bounded->read_image();
    ASSERT_TRUE(img.ok());
    auto d = delta_e(*ref_img, *img);
    ASSERT_TRUE(d.ok());
    EXPECT_LE(d->pct_ge_6, 0.1) << "mean " << d->mean << " max " << d->max;
    EXPECT_LT(d->max, 2.0);

    // The same cut in three parts of its front-to-back order, through the large pool.
    std::vector<NodeId> ids;
    for (const BlockView& b : leaves) ids.push_back(b.id);
    const std::vector<NodeId> order = whole->front_to_back(cam, ids);
    ASSERT_TRUE(whole->begin_frame(cam).ok());
    const size_t third = (order.size() + 2) / 3;
    for (size_t first = 0; first < order.size(); first += third) {
      std::vector<BlockView> part;
      for (size_t i = first; i < std::min(order.size(), first + third); ++i) {
        for (const BlockView& b : leaves) {
          if (b.id == order[i]) part.push_back(b);
        }
      }
      ASSERT_TRUE(whole->draw_more(cam, part).ok());
    }
    auto parts = whole->read_image();
    ASSERT_TRUE(parts.ok());
    EXPECT_EQ(parts->rgb, ref_img->rgb) << "the bricks are in the same slots: the same pixels";
  }
}

TEST(RayCast, BadInputsAreClearErrors) {
  MemoryVolume vol({32, 32, 32}, {16, 16, 16}, DataType::kU8, {1, 1, 1},
                   [](int64_t, int64_t, int64_t) { return 10.0; });
  auto r = make_renderer(vol.geometry());
  ASSERT_TRUE(r);
  const Camera cam = Camera::Orbit({0, 0, 1}, vol.geometry().extent(), 32, 32);
  auto no_tf = r->draw(cam, vol.level(1));
  ASSERT_FALSE(no_tf.ok());
  EXPECT_NE(no_tf.status().message().find("no transfer function"), std::string::npos);
  auto tf = TransferFunction::Preset("mri");
  ASSERT_TRUE(tf.ok());
  ASSERT_TRUE(r->set_transfer_function(*tf).ok());
  const Camera huge = Camera::Orbit({0, 0, 1}, vol.geometry().extent(), 1000000, 10);
  auto big = r->draw(huge, vol.level(1));
  ASSERT_FALSE(big.ok());
  EXPECT_TRUE(big.status().IsInvalidArgument());
  EXPECT_NE(big.status().message().find("impossible"), std::string::npos);
  // A node of another volume.
  BlockView stray = vol.level(1)[0];
  stray.id = NodeId::Make(1, 9, 9, 9);
  auto bad = r->draw(cam, {stray});
  ASSERT_FALSE(bad.ok());
  EXPECT_TRUE(bad.status().IsInvalidArgument());
  auto bad_tf = r->set_transfer_function(*tf, 5, 5);
  EXPECT_FALSE(bad_tf.ok());
  RenderOptions o;
  o.sampling_rate = 0.5;
  EXPECT_FALSE(Renderer::Create(*testing::context(), vol.geometry(), o).ok());
}

// Entry distance of a ray into a box, or +inf.
double entry(const Vec3& eye, const Vec3& dir, const Vec3& lo, const Vec3& hi, double* exit) {
  double t0 = 0, t1 = 1e30;
  for (int a = 0; a < 3; ++a) {
    double inv = 1.0 / (std::fabs(dir[a]) < 1e-12 ? 1e-12 : dir[a]);
    double ta = (lo[a] - eye[a]) * inv, tb = (hi[a] - eye[a]) * inv;
    t0 = std::max(t0, std::min(ta, tb));
    t1 = std::min(t1, std::max(ta, tb));
  }
  *exit = t1;
  return t1 > t0 ? t0 : 1e30;
}

TEST(VisibilityOrder, NoBlockIsDrawnAfterOneItHides) {
  const Layout lay({100, 90, 70}, {16, 16, 16});
  // A mixed cut: level 2 everywhere, some nodes refined to leaves, some kept at level 1.
  std::vector<NodeId> cut;
  std::mt19937 rng(3);
  for (NodeId n1 : lay.level_nodes(1)) {
    if (rng() % 3 == 0) {
      cut.push_back(n1);
      continue;
    }
    NodeId k2[8];
    for (int i = 0, c = lay.children(n1, k2); i < c; ++i) {
      if (rng() % 2 == 0) {
        cut.push_back(k2[i]);
        continue;
      }
      NodeId k3[8];
      for (int j = 0, d = lay.children(k2[i], k3); j < d; ++j) cut.push_back(k3[j]);
    }
  }
  ASSERT_GT(cut.size(), 50u);
  for (const Vec3 eye : {Vec3{-50, 40, 30}, Vec3{150, 140, -60}, Vec3{50, 45, 200}, Vec3{50, 45, 35}}) {
    std::vector<size_t> order = front_to_back(lay, cut, eye);
    ASSERT_EQ(order.size(), cut.size());
    std::vector<size_t> rank(cut.size());
    for (size_t i = 0; i < order.size(); ++i) rank[order[i]] = i;
    for (int ray = 0; ray < 400; ++ray) {
      std::uniform_real_distribution<double> u(0, 1);
      const Vec3 target{u(rng) * 100, u(rng) * 90, u(rng) * 70};
      Vec3 dir{target.x - eye.x, target.y - eye.y, target.z - eye.z};
      std::vector<std::pair<double, size_t>> hits;
      for (size_t i = 0; i < cut.size(); ++i) {
        const Box3 b = lay.world_box(cut[i]);
        double t1;
        const double t0 = entry(eye, dir, {double(b.lo.x), double(b.lo.y), double(b.lo.z)},
                                {double(b.hi.x), double(b.hi.y), double(b.hi.z)}, &t1);
        if (t0 < 1e29 && t1 - t0 > 1e-9) hits.push_back({t0, i});
      }
      std::sort(hits.begin(), hits.end());
      for (size_t h = 1; h < hits.size(); ++h) {
        ASSERT_LT(rank[hits[h - 1].second], rank[hits[h].second])
            << cut[hits[h - 1].second].ToString() << " hides " << cut[hits[h].second].ToString();
      }
    }
  }
}

TEST(BrickPool, UploadsOnlyNewBlocksAndEvictsLeastRecentlyUsed) {
  GlContext* ctx = testing::context();
  ASSERT_NE(ctx, nullptr);
  MemoryVolume vol({64, 64, 64}, {16, 16, 16}, DataType::kI16, {1, 1, 1}, structured);
  auto pool = BrickPool::Create(DataType::kI16, vol.layout().apron_dims(), 12, ctx->max_3d_texture_size());
  ASSERT_TRUE(pool.ok()) << pool.status().ToString();
  BrickPool& p = **pool;
  ASSERT_GE(p.capacity(), 12);
  const int cap = p.capacity();
  auto leaves = vol.level(vol.layout().leaf_level());
  ASSERT_GE(static_cast<int>(leaves.size()), cap + 10);
  auto ptrs = [&](int first, int n) {
    std::vector<const BlockView*> v;
    for (int i = first; i < first + n; ++i) v.push_back(&leaves[i]);
    return v;
  };
  std::vector<int> slots;
  ASSERT_TRUE(p.make_resident(ptrs(0, 10), &slots).ok());
  EXPECT_EQ(p.stats().uploads, 10);
  ASSERT_TRUE(p.make_resident(ptrs(0, 10), &slots).ok());
  EXPECT_EQ(p.stats().uploads, 10);
  EXPECT_EQ(p.stats().hits, 10);
  // Blocks 5..14: 5 resident, 5 new; the free slots go first, then the LRU (0..4).
  ASSERT_TRUE(p.make_resident(ptrs(5, 10), &slots).ok());
  EXPECT_EQ(p.stats().uploads, 15);
  EXPECT_EQ(p.stats().evictions, std::max(0, 15 - cap));
  for (int i = 5; i < 15; ++i) EXPECT_TRUE(p.resident(leaves[i].id));
  // The data landed where the slot says.
  const int slot = slots[3];
  const Int3 o = p.slot_origin(slot);
  const Dims3 b = p.brick();
  std::vector<int16_t> back(static_cast<size_t>(b.count()));
  glGetTextureSubImage(p.texture(), 0, static_cast<GLint>(o.x), static_cast<GLint>(o.y),
                       static_cast<GLint>(o.z), static_cast<GLsizei>(b.x), static_cast<GLsizei>(b.y),
                       static_cast<GLsizei>(b.z), GL_RED, GL_SHORT,
                       static_cast<GLsizei>(back.size() * 2), back.data());
  EXPECT_EQ(std::memcmp(back.data(), leaves[8].voxels, back.size() * 2), 0);
  // Too many at once, or twice the same block: clear errors.
  EXPECT_FALSE(p.make_resident(ptrs(0, cap + 1), &slots).ok());
  std::vector<const BlockView*> twice{&leaves[0], &leaves[0]};
  EXPECT_FALSE(p.make_resident(twice, &slots).ok());
}

TEST(BrickPool, ValueRangesIncludeTheApron) {
  GlContext* ctx = testing::context();
  ASSERT_NE(ctx, nullptr);
  MemoryVolume vol({32, 16, 16}, {16, 16, 16}, DataType::kU8, {1, 1, 1},
                   [](int64_t x, int64_t, int64_t) { return x < 16 ? 10.0 : 200.0; });
  auto pool = BrickPool::Create(DataType::kU8, vol.layout().apron_dims(), 2, ctx->max_3d_texture_size());
  ASSERT_TRUE(pool.ok());
  auto leaves = vol.level(vol.layout().leaf_level());
  std::vector<int> slots;
  ASSERT_TRUE((*pool)->make_resident({&leaves[0], &leaves[1]}, &slots).ok());
  EXPECT_EQ((*pool)->value_range(slots[0]).lo, 10);
  EXPECT_EQ((*pool)->value_range(slots[0]).hi, 200);  // its apron reaches x = 16
}

}  // namespace
}  // namespace voltree::render
