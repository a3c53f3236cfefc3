// Progressive drawing (issue 15 item 4): the stand-in cut (render/progressive.h), the
// background source over the local one (storage/background_block_source.h), and a
// progressive FramePipeline that refines to the image of a blocking one.
#include "render/progressive.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <set>
#include <thread>

#include "render/frame.h"
#include "render/image.h"
#include "render/image_metrics.h"
#include "render_test_util.h"
#include "storage/background_block_source.h"
#include "storage/block_source.h"
#include "storage/store.h"
#include "storage/transfer_function.h"

namespace voltree::render {
namespace {

using namespace std::chrono_literals;

BlockView view_of(const Layout& layout, NodeId n) {
  BlockView v;
  v.id = n;
  v.level = n.level();
  v.world_box = layout.world_box(n);
  return v;
}

std::set<NodeId> ids(const std::vector<BlockView>& views) {
  std::set<NodeId> out;
  for (const BlockView& v : views) out.insert(v.id);
  return out;
}

// Damaged blocks (Lease::failed): the cut keeps clear of them. A damaged node, what lies
// under it, and its siblings give way to its parent; the nesting of two damaged regions
// gives one stand-in; a damaged root leaves nothing to draw there.
TEST(AroundDamage, ADamagedBlockAndWhatLiesUnderItGiveWayToItsParent) {
  const Layout layout(Dims3{64, 64, 64}, Dims3{8, 8, 8});  // levels 0..3
  NodeId kids[8], grand[8], great[8];
  ASSERT_EQ(layout.children(layout.root(), kids), 8);
  ASSERT_EQ(layout.children(kids[0], grand), 8);
  ASSERT_EQ(layout.children(grand[1], great), 8);
  // The cut: grand[1]'s children, grand[0] and grand[2..7], the other seven kids.
  std::vector<NodeId> cut(great, great + 8);
  cut.push_back(grand[0]);
  cut.insert(cut.end(), grand + 2, grand + 8);
  cut.insert(cut.end(), kids + 1, kids + 8);

  DamageAvoided none = around_damage(layout, cut, {});
  EXPECT_EQ(none.cut, cut);
  EXPECT_EQ(none.replaced, 0);

  // great[3] damaged: grand[1] stands in for its eight children, in the place of the first.
  DamageAvoided one = around_damage(layout, cut, {great[3]});
  std::vector<NodeId> want = {grand[1], grand[0]};
  want.insert(want.end(), grand + 2, grand + 8);
  want.insert(want.end(), kids + 1, kids + 8);
  EXPECT_EQ(one.cut, want);
  EXPECT_EQ(one.replaced, 8);
  EXPECT_EQ(one.lost, 0);

  // grand[1] damaged (so its children fail too), and grand[5]: kids[0] covers them all.
  DamageAvoided nested = around_damage(layout, cut, {grand[1], great[0], great[6], grand[5]});
  want = {kids[0]};
  want.insert(want.end(), kids + 1, kids + 8);
  EXPECT_EQ(nested.cut, want);
  EXPECT_EQ(nested.replaced, 15);

  // The root damaged: nothing under it can be drawn.
  DamageAvoided root = around_damage(layout, cut, {layout.root()});
  EXPECT_TRUE(root.cut.empty());
  EXPECT_EQ(root.lost, static_cast<int>(cut.size()));
  // A damaged node the cut does not reach changes nothing.
  EXPECT_EQ(around_damage(layout, cut, {NodeId::Make(3, 7, 7, 7)}).cut, cut);
}

TEST(StandInCut, AMissingBlockIsCoveredByItsNearestResidentAncestor) {
  const Layout layout(Dims3{64, 64, 64}, Dims3{16, 16, 16});
  NodeId kids[8];
  ASSERT_EQ(layout.children(layout.root(), kids), 8);
  NodeId grandkids[8];
  ASSERT_EQ(layout.children(kids[0], grandkids), 8);
  // The cut: kids[0]'s eight children and the other seven kids.
  std::vector<NodeId> cut(grandkids, grandkids + 8);
  cut.insert(cut.end(), kids + 1, kids + 8);

  std::unordered_map<NodeId, BlockView> resident;
  for (NodeId n : cut) resident.emplace(n, view_of(layout, n));
  StandInCut all = stand_in_cut(layout, cut, resident);
  EXPECT_EQ(ids(all.draw), std::set<NodeId>(cut.begin(), cut.end()));
  EXPECT_EQ(all.missing, 0);
  EXPECT_EQ(all.stand_ins, 0);

  // One grandchild missing: kids[0] stands in for its eight children (no overlap), the rest
  // are drawn themselves.
  resident.erase(grandkids[3]);
  resident.emplace(kids[0], view_of(layout, kids[0]));
  StandInCut one = stand_in_cut(layout, cut, resident);
  std::set<NodeId> expected(kids, kids + 8);
  EXPECT_EQ(ids(one.draw), expected);
  EXPECT_EQ(one.missing, 8);
  EXPECT_EQ(one.stand_ins, 1);

  // kids[0] not there either: the root covers everything.
  resident.erase(kids[0]);
  resident.emplace(layout.root(), view_of(layout, layout.root()));
  StandInCut root = stand_in_cut(layout, cut, resident);
  EXPECT_EQ(ids(root.draw), std::set<NodeId>{layout.root()});
  EXPECT_EQ(root.missing, static_cast<int>(cut.size()));
  EXPECT_EQ(root.uncovered, 0);

  // Nothing resident: nothing drawn, every block uncovered.
  StandInCut none = stand_in_cut(layout, cut, {});
  EXPECT_TRUE(none.draw.empty());
  EXPECT_EQ(none.uncovered, static_cast<int>(cut.size()));
}

TEST(StandInCut, AMissingBlockIsCoveredByFinerResidentBlocksBeforeAnAncestor) {
  const Layout layout(Dims3{64, 64, 64}, Dims3{8, 8, 8});  // levels 0..3
  NodeId kids[8];
  ASSERT_EQ(layout.children(layout.root(), kids), 8);
  NodeId grandkids[8];
  ASSERT_EQ(layout.children(kids[0], grandkids), 8);
  const std::vector<NodeId> cut(kids, kids + 8);
  // The last cut was finer under kids[0]: its eight children are resident, kids[0] is not.
  std::unordered_map<NodeId, BlockView> resident;
  resident.emplace(layout.root(), view_of(layout, layout.root()));
  for (int k = 1; k < 8; ++k) resident.emplace(kids[k], view_of(layout, kids[k]));
  for (NodeId g : grandkids) resident.emplace(g, view_of(layout, g));
  StandInCut finer = stand_in_cut(layout, cut, resident);
  std::set<NodeId> expected(kids + 1, kids + 8);
  expected.insert(grandkids, grandkids + 8);
  EXPECT_EQ(ids(finer.draw), expected) << "not the root: the finer blocks stand in";
  EXPECT_EQ(finer.missing, 1);
  EXPECT_EQ(finer.finer, 1);
  EXPECT_EQ(finer.stand_ins, 8);

  // Two levels finer: grandkids[5] replaced by its eight children.
  NodeId great[8];
  ASSERT_EQ(layout.children(grandkids[5], great), 8);
  resident.erase(grandkids[5]);
  for (NodeId g : great) resident.emplace(g, view_of(layout, g));
  StandInCut deeper = stand_in_cut(layout, cut, resident);
  expected.erase(grandkids[5]);
  expected.insert(great, great + 8);
  EXPECT_EQ(ids(deeper.draw), expected);
  EXPECT_EQ(deeper.stand_ins, 15);

  // A hole under kids[0]: the finer blocks do not cover it, so its ancestor, the root, stands
  // in, and covers the whole cut.
  resident.erase(great[2]);
  StandInCut hole = stand_in_cut(layout, cut, resident);
  EXPECT_EQ(ids(hole.draw), std::set<NodeId>{layout.root()});
  EXPECT_EQ(hole.finer, 0);
  EXPECT_EQ(hole.missing, 8);
}

TEST(BackgroundBlockSource, DeliversTheWholeCutWithoutBlockingAcquire) {
  auto store = Store::Open(testing::ct_store());
  ASSERT_TRUE(store.ok()) << store.status().ToString();
  auto source = make_background_block_source(make_local_block_source(**store, size_t{64} << 20), 4);
  const Layout& layout = (*store)->layout();
  const std::vector<NodeId> cut = layout.level_nodes(layout.leaf_level());
  auto lease = source->acquire(cut);
  ASSERT_TRUE(lease.ok()) << lease.status().ToString();
  EXPECT_EQ((*lease)->ready().size() + (*lease)->pending(), cut.size());
  ASSERT_TRUE((*lease)->wait_all(120s).ok());
  EXPECT_EQ((*lease)->pending(), 0u);
  EXPECT_EQ(ids((*lease)->ready()), std::set<NodeId>(cut.begin(), cut.end()));
  // The same voxels as the local source's.
  auto direct_source = make_local_block_source(**store, size_t{64} << 20);
  auto direct = direct_source->acquire({cut[5]});
  ASSERT_TRUE(direct.ok());
  const size_t bytes = static_cast<size_t>(layout.voxels_with_apron()) * dtype_size((*store)->meta().dtype);
  const auto& ready = (*lease)->ready();
  auto it = std::find_if(ready.begin(), ready.end(), [&](const BlockView& v) { return v.id == cut[5]; });
  ASSERT_NE(it, ready.end());
  EXPECT_EQ(std::memcmp(it->voxels, (*direct)->ready()[0].voxels, bytes), 0);
  // A lease dropped before it is served costs nothing more and breaks nothing.
  { ASSERT_TRUE(source->acquire(cut).ok()); }
  auto again = source->acquire({cut[0], cut[1]});
  ASSERT_TRUE(again.ok());
  ASSERT_TRUE((*again)->wait_all(60s).ok());
  EXPECT_EQ((*again)->ready().size(), 2u);
}

// What the FramePipeline tests below draw: the CT, ct-bone in its stored units, a 160x128
// frame of 60 blocks, and a blocking pipeline over the local source (its reference).
struct CtFrame {
  std::unique_ptr<Store> store;
  TransferFunction tf;
  FrameRequest rq;
  std::unique_ptr<BlockSource> local;
  std::unique_ptr<FramePipeline> blocking;
};
::testing::AssertionResult ct_frame(CtFrame* f) {
  auto store = Store::Open(testing::ct_store());
  if (!store.ok()) return ::testing::AssertionFailure() << store.status().ToString();
  f->store = std::move(store).value();
  const StoreMeta& meta = f->store->meta();
  auto tf = TransferFunction::Load("ct-bone");
  if (!tf.ok()) return ::testing::AssertionFailure() << tf.status().ToString();
  f->tf = tf->in_stored_units(meta.scale_slope, meta.scale_inter);
  f->rq.view = *parse_view("60,20,1.2");
  f->rq.width = 160;
  f->rq.height = 128;
  f->rq.budget = 60;
  f->local = make_local_block_source(*f->store, size_t{256} << 20);
  auto blocking = FramePipeline::Create(*testing::context(), *f->store, *f->local);
  if (!blocking.ok()) return ::testing::AssertionFailure() << blocking.status().ToString();
  f->blocking = std::move(blocking).value();
  Status st = f->blocking->set_transfer_function(f->tf);
  if (!st.ok()) return ::testing::AssertionFailure() << st.ToString();
  return ::testing::AssertionSuccess();
}

TEST(FramePipeline, ProgressiveFramesRefineToTheBlockingImage) {
  CtFrame f;
  ASSERT_TRUE(ct_frame(&f));
  const FrameRequest& rq = f.rq;
  const TransferFunction& stored = f.tf;
  auto want = f.blocking->render(rq);
  ASSERT_TRUE(want.ok()) << want.status().ToString();
  auto want_image = f.blocking->read_image();
  ASSERT_TRUE(want_image.ok());

  auto background = make_background_block_source(make_local_block_source(*f.store, size_t{256} << 20), 2);
  auto progressive = FramePipeline::Create(*testing::context(), *f.store, *background);
  ASSERT_TRUE(progressive.ok());
  ASSERT_TRUE((*progressive)->set_transfer_function(stored).ok());
  // A moving frame: half the resolution, the savings on.
  FrameRequest moving = rq;
  moving.progressive = true;
  moving.draw_scale = 0.5;
  moving.visibility_theta_deg = 5;
  moving.front_fraction = 0.6;
  auto first = (*progressive)->render(moving);
  ASSERT_TRUE(first.ok()) << first.status().ToString();
  EXPECT_EQ(first->draw_width, 80);
  EXPECT_EQ(first->draw_height, 64);
  EXPECT_TRUE(first->new_lease);
  EXPECT_GT(first->stats.drawn + first->missing, 0);
  // Turned by 2° < θ: the estimate is kept.
  moving.view.azimuth_deg += 2;
  auto turned = (*progressive)->render(moving);
  ASSERT_TRUE(turned.ok());
  EXPECT_TRUE(turned->visibility_reused);

  // Still: full resolution, redrawn as blocks arrive until the cut is complete.
  FrameRequest still = rq;
  still.progressive = true;
  FrameReport last;
  bool first_reused = true;
  const auto deadline = std::chrono::steady_clock::now() + 120s;
  int frames = 0;
  do {
    auto r = (*progressive)->render(still);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    last = *r;
    if (frames == 0) first_reused = last.visibility_reused;
    ++frames;
    if (!last.complete) std::this_thread::sleep_for(5ms);
  } while (!last.complete && std::chrono::steady_clock::now() < deadline);
  ASSERT_TRUE(last.complete) << "missing " << last.missing;
  EXPECT_FALSE(first_reused);  // the first still frame estimates afresh (exactly)...
  if (frames > 1) {
    EXPECT_TRUE(last.visibility_reused);  // ...and later ones keep it
  }
  EXPECT_EQ(last.draw_width, 160);
  EXPECT_EQ(last.stats.blocks, want->stats.blocks);
  EXPECT_EQ(last.blocks_per_level, want->blocks_per_level);
  auto image = (*progressive)->read_image();
  ASSERT_TRUE(image.ok());
  auto de = delta_e(*image, *want_image);
  ASSERT_TRUE(de.ok());
  EXPECT_LE(de->pct_ge_6, 0.1);
  std::printf("refined in %d frames\n", frames);
}

// A damaged block of the cut (a flipped byte in its coefficients) does not stop a
// progressive pipeline (the viewer's): the frames go on, its parent stands in from then
// on, and the image is the undamaged one but in that region.
TEST(FramePipeline, ProgressiveFramesDrawAroundADamagedBlock) {
  CtFrame f;
  ASSERT_TRUE(ct_frame(&f));
  const FrameRequest& rq = f.rq;
  const TransferFunction& stored = f.tf;
  const Store& clean = *f.store;
  FrameReport unused;
  auto cut = f.blocking->select_cut(rq, &unused);
  ASSERT_TRUE(cut.ok());
  auto want = f.blocking->render(rq);
  ASSERT_TRUE(want.ok()) << want.status().ToString();
  auto want_image = f.blocking->read_image();
  ASSERT_TRUE(want_image.ok());

  // The victim: a block of the cut below the root with coefficients enough to find.
  testing::TempDir dir;
  const std::string copy = dir.path + "/ct.voltree";
  std::filesystem::copy(testing::ct_store(), copy, std::filesystem::copy_options::recursive);
  NodeId victim;
  std::string coded;
  for (NodeId n : *cut) {
    auto rec = clean.node(n);
    if (n.level() == 0 || !rec.ok() || rec->is_constant() || rec->coef_bytes < 2000) continue;
    auto c = clean.coefficients(n);
    ASSERT_TRUE(c.ok());
    victim = n;
    coded = c->substr(c->size() / 2 - 32, 64);
    break;
  }
  ASSERT_FALSE(coded.empty()) << "no block of the cut to damage";
  {
    std::fstream f(copy + "/data.mdb", std::ios::in | std::ios::out | std::ios::binary);
    std::string bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    const size_t at = bytes.find(coded);
    ASSERT_NE(at, std::string::npos);
    ASSERT_EQ(bytes.find(coded, at + 1), std::string::npos);
    f.seekp(static_cast<std::streamoff>(at + 32));
    const char c = static_cast<char>(bytes[at + 32] ^ 0x5a);
    f.write(&c, 1);
    ASSERT_TRUE(static_cast<bool>(f));
  }

  auto damaged = Store::Open(copy);
  ASSERT_TRUE(damaged.ok()) << damaged.status().ToString();
  auto background = make_background_block_source(make_local_block_source(**damaged, size_t{256} << 20), 2);
  auto progressive = FramePipeline::Create(*testing::context(), **damaged, *background);
  ASSERT_TRUE(progressive.ok());
  ASSERT_TRUE((*progressive)->set_transfer_function(stored).ok());
  FrameRequest still = rq;
  still.progressive = true;
  // As the viewer does: a frame, then polls, and a frame again only when something arrived.
  auto r = (*progressive)->render(still);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  FrameReport last = *r;
  const auto deadline = std::chrono::steady_clock::now() + 120s;
  while (!last.complete && std::chrono::steady_clock::now() < deadline) {
    auto arrived = (*progressive)->poll_arrivals();
    ASSERT_TRUE(arrived.ok()) << arrived.status().ToString();
    if (*arrived == 0) {
      std::this_thread::sleep_for(5ms);
      continue;
    }
    r = (*progressive)->render(still);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    last = *r;
  }
  ASSERT_TRUE(last.complete) << "missing " << last.missing;
  EXPECT_TRUE((*progressive)->damaged().contains(victim)) << victim.ToString();
  EXPECT_TRUE((*progressive)->damage().IsCorruption());
  // Every block of the cut under the victim's parent gives way to it.
  const Layout& layout = clean.layout();
  const NodeId parent = layout.parent(victim);
  int under = 0;
  for (NodeId n : *cut) {
    for (NodeId a = n; a.level() > parent.level(); a = layout.parent(a)) {
      if (layout.parent(a) == parent) {
        ++under;
        break;
      }
    }
  }
  EXPECT_EQ(last.damaged, under);
  // The image is the undamaged store's with that parent in the cut, drawn blocking.
  const DamageAvoided around = around_damage(layout, *cut, {victim});
  FrameRequest explicit_cut = rq;
  explicit_cut.cut = &around.cut;
  auto stand_in = f.blocking->render(explicit_cut);
  ASSERT_TRUE(stand_in.ok()) << stand_in.status().ToString();
  auto stand_in_image = f.blocking->read_image();
  ASSERT_TRUE(stand_in_image.ok());
  auto image = (*progressive)->read_image();
  ASSERT_TRUE(image.ok());
  testing::save_for_inspection("damaged_progressive", *image);
  auto de = delta_e(*image, *stand_in_image);
  ASSERT_TRUE(de.ok());
  EXPECT_LE(de->pct_ge_6, 0.1);
  auto against_clean = delta_e(*image, *want_image);
  ASSERT_TRUE(against_clean.ok());
  std::printf("%s damaged: %d blocks of the cut gave way to %s; against the undamaged image %.2f%% of pixels "
              "with dE >= 6, against the clean store's image of that cut %.2f%%\n",
              victim.ToString().c_str(), last.damaged, parent.ToString().c_str(), against_clean->pct_ge_6,
              de->pct_ge_6);
}

}  // namespace
}  // namespace voltree::render
