// FramePipeline (render/frame.h) on the CT: frames are a pure function of the request,
// and what a pipeline keeps between frames (bricks, errors, the opacity volume) is reused.
#include "render/frame.h"

#include <gtest/gtest.h>

#include "render/image.h"
#include "render/image_metrics.h"
#include "render_test_util.h"
#include "storage/block_source.h"
#include "storage/store.h"
#include "storage/transfer_function.h"

namespace voltree::render {
namespace {

struct Fixture {
  std::unique_ptr<Store> store;
  std::unique_ptr<BlockSource> source;
  std::unique_ptr<FramePipeline> pipeline;
};

Fixture open_ct(const char* tf_name = "ct-bone") {
  Fixture f;
  auto store = Store::Open(testing::ct_store());
  EXPECT_TRUE(store.ok()) << store.status().ToString();
  if (!store.ok()) return f;
  f.store = std::move(store).value();
  f.source = make_local_block_source(*f.store, size_t{256} << 20);
  auto p = FramePipeline::Create(*testing::context(), *f.store, *f.source);
  EXPECT_TRUE(p.ok()) << p.status().ToString();
  if (!p.ok()) return f;
  f.pipeline = std::move(p).value();
  auto tf = TransferFunction::Load(tf_name);
  EXPECT_TRUE(tf.ok());
  const StoreMeta& meta = f.store->meta();
  EXPECT_TRUE(f.pipeline->set_transfer_function(tf->in_stored_units(meta.scale_slope, meta.scale_inter)).ok());
  return f;
}

FrameRequest request(const char* view, int64_t budget) {
  FrameRequest rq;
  rq.view = *parse_view(view);
  rq.width = 160;
  rq.height = 128;
  rq.budget = budget;
  return rq;
}

TEST(FramePipeline, ReusesBricksAndErrorsAndDrawsTheSameImage) {
  ASSERT_FALSE(testing::ct_store().empty());
  Fixture a = open_ct();
  ASSERT_TRUE(a.pipeline);
  const FrameRequest rq = request("30,15,1", 40);
  auto first = a.pipeline->render(rq);
  ASSERT_TRUE(first.ok()) << first.status().ToString();
  auto image1 = a.pipeline->read_image();
  ASSERT_TRUE(image1.ok());
  EXPECT_GT(first->stats.uploaded, 0);
  EXPECT_LE(first->stats.blocks, 40);
  EXPECT_TRUE(first->visibility_used);

  // The same request again: nothing uploaded, the same pixels.
  auto second = a.pipeline->render(rq);
  ASSERT_TRUE(second.ok());
  EXPECT_EQ(second->stats.uploaded, 0);
  EXPECT_EQ(second->stats.blocks, first->stats.blocks);
  EXPECT_EQ(second->blocks_per_level, first->blocks_per_level);
  auto image2 = a.pipeline->read_image();
  ASSERT_TRUE(image2.ok());
  EXPECT_EQ(image2->rgb, image1->rgb);

  // Another view, metric and budget in between, then back: still the first image (its
  // bricks stayed in their slots of an atlas that was sized once), and equal to what a
  // fresh pipeline draws for it.
  FrameRequest other = request("200,-20,1.4", 80);
  other.reading = reading_preset(LodMetric::kMse);
  ASSERT_TRUE(a.pipeline->render(other).ok());
  ASSERT_TRUE(a.pipeline->render(request("90,30,1", 0)).ok());
  ASSERT_TRUE(a.pipeline->render(rq).ok());
  auto image3 = a.pipeline->read_image();
  ASSERT_TRUE(image3.ok());
  EXPECT_EQ(image3->rgb, image1->rgb);

  Fixture b = open_ct();
  ASSERT_TRUE(b.pipeline);
  ASSERT_TRUE(b.pipeline->render(rq).ok());
  auto fresh = b.pipeline->read_image();
  ASSERT_TRUE(fresh.ok());
  EXPECT_EQ(fresh->rgb, image1->rgb);
}

TEST(FramePipeline, ATransferFunctionChangeIsUsedAtTheNextFrame) {
  ASSERT_FALSE(testing::ct_store().empty());
  Fixture a = open_ct("ct-bone");
  ASSERT_TRUE(a.pipeline);
  const FrameRequest rq = request("30,15,1", 40);
  ASSERT_TRUE(a.pipeline->render(rq).ok());
  auto bone = a.pipeline->read_image();
  ASSERT_TRUE(bone.ok());

  auto skin = TransferFunction::Load("ct-skin-bone");
  ASSERT_TRUE(skin.ok());
  const StoreMeta& meta = a.store->meta();
  ASSERT_TRUE(a.pipeline->set_transfer_function(skin->in_stored_units(meta.scale_slope, meta.scale_inter)).ok());
  ASSERT_TRUE(a.pipeline->render(rq).ok());
  auto changed = a.pipeline->read_image();
  ASSERT_TRUE(changed.ok());

  Fixture b = open_ct("ct-skin-bone");
  ASSERT_TRUE(b.pipeline);
  ASSERT_TRUE(b.pipeline->render(rq).ok());
  auto fresh = b.pipeline->read_image();
  ASSERT_TRUE(fresh.ok());
  // Errors, emptiness and the opacity volume all redone: the image of a fresh pipeline, up
  // to the rounding of the atlas coordinates (the bricks sit in other slots).
  auto d = delta_e(*changed, *fresh);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->pct_ge_6, 0.0);
  EXPECT_LT(d->max, 2.0);
  EXPECT_GT(testing::pct_noticeable(*bone, *changed), 1.0);
}

TEST(FramePipeline, NoTransferFunctionIsAnError) {
  ASSERT_FALSE(testing::ct_store().empty());
  auto store = Store::Open(testing::ct_store());
  ASSERT_TRUE(store.ok());
  auto source = make_local_block_source(**store, size_t{64} << 20);
  auto p = FramePipeline::Create(*testing::context(), **store, *source);
  ASSERT_TRUE(p.ok());
  auto r = (*p)->render(request("30,15,1", 10));
  EXPECT_FALSE(r.ok());
}

}  // namespace
}  // namespace voltree::render
