// FramePipeline (render/frame.h) on the CT: frames are a pure function of the request,
// and what a pipeline keeps between frames (bricks, errors, the opacity volume) is reused.
#include "render/frame.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <thread>

#include "render/image.h"
#include "render/image_metrics.h"
#include "render_test_util.h"
#include "storage/block_source.h"
#include "storage/errors.h"
#include "storage/lazy_errors.h"
#include "storage/store.h"
#include "storage/transfer_function.h"

namespace voltree::render {
namespace {

struct Fixture {
  std::unique_ptr<Store> store;
  std::unique_ptr<BlockSource> source;
  std::unique_ptr<FramePipeline> pipeline;
};

Fixture open_ct(const char* tf_name = "ct-bone", const FramePipelineOptions& options = {}) {
  Fixture f;
  auto store = Store::Open(testing::ct_store());
  EXPECT_TRUE(store.ok()) << store.status().ToString();
  if (!store.ok()) return f;
  f.store = std::move(store).value();
  f.source = make_local_block_source(*f.store, size_t{256} << 20);
  auto p = FramePipeline::Create(*testing::context(), *f.store, *f.source, options);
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

// Streaming (issue 16 item 1): a cut drawn in front-to-back parts, compositing carried
// across them, is the image of the cut drawn at once.
struct StreamRun {
  Image image;
  FrameReport report;
  int pool_capacity = 0;
  int64_t pool_bytes = 0;  // the atlas's bytes on the GPU
};

StreamRun render_streamed(const FrameRequest& rq, const FramePipelineOptions& options, size_t cache_bytes) {
  StreamRun run;
  auto store = Store::Open(testing::ct_store());
  EXPECT_TRUE(store.ok());
  if (!store.ok()) return run;
  auto source = make_local_block_source(**store, cache_bytes);
  auto p = FramePipeline::Create(*testing::context(), **store, *source, options);
  EXPECT_TRUE(p.ok()) << p.status().ToString();
  if (!p.ok()) return run;
  auto tf = TransferFunction::Load("ct-bone");
  EXPECT_TRUE(tf.ok());
  const StoreMeta& meta = (*store)->meta();
  EXPECT_TRUE((*p)->set_transfer_function(tf->in_stored_units(meta.scale_slope, meta.scale_inter)).ok());
  auto report = (*p)->render(rq);
  EXPECT_TRUE(report.ok()) << report.status().ToString();
  if (!report.ok()) return run;
  run.report = *report;
  auto image = (*p)->read_image();
  EXPECT_TRUE(image.ok());
  if (image.ok()) run.image = std::move(image).value();
  const BrickPool* pool = (*p)->renderer().pool();
  run.pool_capacity = pool->capacity();
  run.pool_bytes = pool->atlas_dims().count() * int64_t{texel_format(meta.dtype).gpu_bytes};
  return run;
}

TEST(FramePipeline, AStreamedCutIsTheImageOfOneBatch) {
  ASSERT_FALSE(testing::ct_store().empty());
  const size_t cache = size_t{256} << 20;
  for (const char* view : {"30,15,1", "200,-40,1.6"}) {
    for (int64_t budget : {0, 120}) {
      const FrameRequest rq = request(view, budget);
      const StreamRun one = render_streamed(rq, {}, cache);
      ASSERT_EQ(one.report.batches, 1) << view << " " << budget;
      ASSERT_GT(one.report.stats.blocks, 40);

      // Parts of 7 blocks, the brick pool holding the whole cut: the same draw calls in the
      // same order into the same atlas slots, so the same pixels.
      FramePipelineOptions parts;
      parts.stream_blocks = 7;
      const StreamRun streamed = render_streamed(rq, parts, cache);
      EXPECT_EQ(streamed.report.batches, (one.report.stats.blocks + 6) / 7) << view << " " << budget;
      EXPECT_EQ(streamed.report.stats.blocks, one.report.stats.blocks);
      EXPECT_EQ(streamed.report.stats.drawn, one.report.stats.drawn);
      EXPECT_EQ(streamed.report.stats.passes, streamed.report.batches);
      EXPECT_EQ(streamed.image.rgb, one.image.rgb) << view << " " << budget;

      // And a brick pool of 20 slots' bytes: pool-sized passes within each part, the bricks in
      // other slots (a few pixels by ΔE < 1: the rounding of the atlas coordinates).
      FramePipelineOptions small = parts;
      small.stream_blocks = 50;
      const int64_t brick_bytes = 34 * 34 * 34 * 2;  // a 32^3 i16 brick with its apron, R16_SNORM
      small.render.pool_bytes = 20 * brick_bytes + brick_bytes / 2;
      const StreamRun pooled = render_streamed(rq, small, cache);
      EXPECT_LE(pooled.pool_bytes, small.render.pool_bytes);
      EXPECT_LE(pooled.pool_capacity, 20);
      EXPECT_GE(pooled.report.stats.passes, (one.report.stats.blocks + 19) / 20);
      EXPECT_EQ(pooled.report.stats.drawn, one.report.stats.drawn);
      auto d = delta_e(pooled.image, one.image);
      ASSERT_TRUE(d.ok());
      EXPECT_LE(d->pct_ge_6, 0.1) << view << " " << budget;
      EXPECT_LT(d->max, 2.0) << view << " " << budget;
    }
  }
}

// The local source bounds its leases by its cache (a quarter each), so a cut larger than
// that streams through it: the memory stays the cache's whatever the cut.
TEST(FramePipeline, TheLocalSourceStreamsACutLargerThanItsCache) {
  ASSERT_FALSE(testing::ct_store().empty());
  const FrameRequest rq = request("30,15,1", 0);
  const StreamRun one = render_streamed(rq, {}, size_t{256} << 20);
  const size_t brick_bytes = 34 * 34 * 34 * 2;
  const StreamRun bounded = render_streamed(rq, {}, 64 * brick_bytes);  // leases of 16 blocks
  EXPECT_EQ(bounded.report.batches, (one.report.stats.blocks + 15) / 16);
  EXPECT_EQ(bounded.image.rgb, one.image.rgb);
}

// The viewer's frames never wait, so they are not streamed: a cut larger than the two parts
// of a streamed frame together is capped to that many blocks (and said so); an LOD cut is
// then selected within that budget.
TEST(FramePipeline, AProgressiveCutLargerThanOneLeaseIsCapped) {
  ASSERT_FALSE(testing::ct_store().empty());
  auto store = Store::Open(testing::ct_store());
  ASSERT_TRUE(store.ok());
  auto source = make_local_block_source(**store, 32 * size_t{34 * 34 * 34 * 2});  // leases of 8
  ASSERT_EQ(source->max_batch_blocks(), 8u);
  auto p = FramePipeline::Create(*testing::context(), **store, *source);
  ASSERT_TRUE(p.ok());
  auto tf = TransferFunction::Load("ct-bone");
  ASSERT_TRUE(tf.ok());
  const StoreMeta& meta = (*store)->meta();
  ASSERT_TRUE((*p)->set_transfer_function(tf->in_stored_units(meta.scale_slope, meta.scale_inter)).ok());
  for (int64_t budget : {0, 40, 16, 10}) {
    FrameRequest rq = request("30,15,1", budget);
    rq.progressive = true;
    auto r = (*p)->render(rq);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    EXPECT_EQ(r->budget_capped, budget == 0 || budget > 16 ? 16 : 0) << budget;
    int cut = 0;
    for (int n : r->blocks_per_level) cut += n;
    EXPECT_LE(cut, 16) << budget;
    EXPECT_GT(cut, 0) << budget;
  }
}

// Progressive frames (the viewer's) compute the image errors off the drawing thread: the
// first frame of a TF selects by the last errors ready (mse's at the very first) and says
// so; once the job is done, the next frame selects exactly the cut of a pipeline that
// computed them synchronously. While an edit's errors are pending and nothing else changed,
// the last ready errors' cut is drawn again (no blocks asked for a stale cut). The job says
// when it is done, after errors_ready() turned true. Edits in a row cancel the older job; a
// pipeline destroyed while its job runs stops it.
TEST(FramePipeline, ProgressiveImageErrorsAreComputedInTheBackgroundToTheSameCut) {
  std::atomic<int> done{0};
  FramePipelineOptions options;
  options.keep_cut_after_job_ms = 0;  // the CT's jobs are quick: kept whatever they took
  options.errors_done = [&] { ++done; };  // from the job's thread: it touches no pipeline
  Fixture f = open_ct("ct-bone", options), ref = open_ct("ct-bone");
  ASSERT_TRUE(f.pipeline && ref.pipeline);
  FrameRequest rq = request("30,15,1", 60);
  rq.reading = reading_preset(LodMetric::kImage);
  rq.progressive = true;
  FrameRequest sync = rq;
  sync.progressive = false;
  const StoreMeta& meta = f.store->meta();
  auto set_tf = [&](FramePipeline& p, const char* name) {
    auto tf = TransferFunction::Load(name);
    ASSERT_TRUE(tf.ok());
    ASSERT_TRUE(p.set_transfer_function(tf->in_stored_units(meta.scale_slope, meta.scale_inter)).ok());
  };
  auto wait_ready = [&] {
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::minutes(2);
    while (!f.pipeline->errors_ready() && std::chrono::steady_clock::now() < deadline)
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    return f.pipeline->errors_ready();
  };
  auto sorted = [](std::vector<NodeId> v) {
    std::sort(v.begin(), v.end());
    return v;
  };
  auto expect_reference_cut = [&](const char* what) {
    FrameReport unused;
    auto want = ref.pipeline->select_cut(sync, &unused);
    ASSERT_TRUE(want.ok()) << want.status().ToString();
    EXPECT_EQ(sorted(f.pipeline->last_cut()), sorted(*want)) << what;
  };

  auto r = f.pipeline->render(rq);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_TRUE(r->errors_pending) << "the first frame: mse's errors stand in";
  {
    // The job says it is done once errors_ready() is true, and once.
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::minutes(2);
    while (done.load() < 1 && std::chrono::steady_clock::now() < deadline)
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    ASSERT_EQ(done.load(), 1);
    EXPECT_TRUE(f.pipeline->errors_ready());
  }
  r = f.pipeline->render(rq);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_FALSE(r->errors_pending);
  EXPECT_FALSE(r->cut_kept);
  expect_reference_cut("ct-bone");
  // The job's evaluation took its pair errors from the metric's first bounds' pass: the
  // tables that pass spared are read into the model's cache behind the frames, for the
  // next edit (at least those of the job's own evaluation, which an equal one names).
  {
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::minutes(2);
    while (f.pipeline->warming_tables() && std::chrono::steady_clock::now() < deadline)
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    EXPECT_FALSE(f.pipeline->warming_tables());
    const TfTables tables = f.pipeline->tf_tables();
    std::unique_ptr<ErrorModel> model = f.pipeline->release_error_model();
    ASSERT_NE(model, nullptr);
    auto fresh = ErrorModel::Open(*f.store);
    ASSERT_TRUE(fresh.ok()) << fresh.status().ToString();
    LazyErrors same(*fresh);
    same.set_transfer_function(tables);
    same.set_metric(ErrorMetric::kImage);
    same.normaliser();
    const size_t spared = same.tables_the_pass_spared().size();
    EXPECT_GT(spared, 0u);
    EXPECT_EQ(fresh->cache_stats().table_reads, 0) << "the normaliser read no table";
    EXPECT_GE(model->cache_stats().cached_nodes, static_cast<int64_t>(spared));
  }

  // The model was released: the next frames compute its errors afresh.
  r = f.pipeline->render(rq);
  ASSERT_TRUE(r.ok());
  ASSERT_TRUE(wait_ready());
  r = f.pipeline->render(rq);
  ASSERT_TRUE(r.ok());
  EXPECT_FALSE(r->errors_pending);
  const std::vector<NodeId> ready_cut = f.pipeline->last_cut();

  // Two edits in a row: the first edit's job is cancelled for the second's. Meanwhile the
  // view is the same, so the ready errors' cut is drawn with the new colours.
  set_tf(*f.pipeline, "mri");
  r = f.pipeline->render(rq);
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->errors_pending);
  EXPECT_TRUE(r->cut_kept);
  EXPECT_EQ(f.pipeline->last_cut(), ready_cut);
  EXPECT_FALSE(r->new_lease) << "no blocks asked for a cut the pending errors replace";
  {
    // Another view is another cut, selected by the last errors ready (or by this TF's own,
    // if the job is done by now: on the CT it is quick).
    FrameRequest turned = rq;
    turned.view.azimuth_deg += 40;
    auto t = f.pipeline->render(turned);
    ASSERT_TRUE(t.ok());
    EXPECT_FALSE(t->cut_kept);
    r = f.pipeline->render(rq);  // and back: kept again while they are pending
    ASSERT_TRUE(r.ok());
    if (r->errors_pending) {
      EXPECT_TRUE(r->cut_kept);
      EXPECT_EQ(f.pipeline->last_cut(), ready_cut);
    }
  }
  set_tf(*f.pipeline, "ct-skin-bone");
  r = f.pipeline->render(rq);
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->errors_pending);
  ASSERT_TRUE(wait_ready());
  r = f.pipeline->render(rq);
  ASSERT_TRUE(r.ok());
  EXPECT_FALSE(r->errors_pending);
  EXPECT_FALSE(r->cut_kept);
  set_tf(*ref.pipeline, "ct-skin-bone");
  expect_reference_cut("ct-skin-bone after mri");

  // A frame that is not progressive computes them itself, as ever.
  FrameReport report;
  auto now = f.pipeline->select_cut(sync, &report);
  ASSERT_TRUE(now.ok());
  EXPECT_FALSE(report.errors_pending);

  // Destroyed with a job running (a new TF's): the destructor stops it.
  set_tf(*f.pipeline, "ct-bone");
  r = f.pipeline->render(rq);
  ASSERT_TRUE(r.ok());
  EXPECT_TRUE(r->errors_pending);
  f.pipeline.reset();
}

// The CT under the image metric, progressive frames, keep_cut_after_job_ms = threshold_ms:
// the first frame, its job waited for and taken by the next frame (whose cut is *ready_cut
// and whose report says how long the job took), then the first edit (ct-bone -> mri) and
// its first frame, *edit.
void first_edit(double threshold_ms, FrameReport* ready, std::vector<NodeId>* ready_cut, FrameReport* edit) {
  FramePipelineOptions options;
  options.keep_cut_after_job_ms = threshold_ms;
  Fixture f = open_ct("ct-bone", options);
  ASSERT_TRUE(f.pipeline);
  FrameRequest rq = request("30,15,1", 60);
  rq.reading = reading_preset(LodMetric::kImage);
  rq.progressive = true;
  ASSERT_TRUE(f.pipeline->render(rq).ok());
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::minutes(2);
  while (!f.pipeline->errors_ready() && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  auto r = f.pipeline->render(rq);
  ASSERT_TRUE(r.ok());
  ASSERT_FALSE(r->errors_pending);
  *ready = *r;
  *ready_cut = f.pipeline->last_cut();
  auto tf = TransferFunction::Load("mri");
  ASSERT_TRUE(tf.ok());
  const StoreMeta& meta = f.store->meta();
  ASSERT_TRUE(f.pipeline->set_transfer_function(tf->in_stored_units(meta.scale_slope, meta.scale_inter)).ok());
  r = f.pipeline->render(rq);
  ASSERT_TRUE(r.ok());
  *edit = *r;
  if (edit->cut_kept) {
    EXPECT_EQ(f.pipeline->last_cut(), *ready_cut);
  }
}

// After quick jobs (shorter than FramePipelineOptions::keep_cut_after_job_ms) an edit's
// pending frame selects a cut by the last ready errors, as before the cut was kept.
TEST(FramePipeline, AfterQuickJobsAPendingFrameSelectsItsOwnCut) {
  FrameReport ready, edit;
  std::vector<NodeId> ready_cut;
  ASSERT_NO_FATAL_FAILURE(first_edit(1e9, &ready, &ready_cut, &edit));
  EXPECT_TRUE(edit.errors_pending);
  EXPECT_FALSE(edit.cut_kept);
}

// Before any edit's job, the first edit goes by the metric's first job (divided by
// FramePipelineOptions::first_job_per_edit): after a first job longer than the threshold
// times that, the first edit keeps the cut. The CT's first job takes milliseconds, so the
// threshold here is a microsecond.
TEST(FramePipeline, AfterASlowFirstJobTheFirstEditKeepsTheCut) {
  FrameReport ready, edit;
  std::vector<NodeId> ready_cut;
  ASSERT_NO_FATAL_FAILURE(first_edit(1e-3, &ready, &ready_cut, &edit));
  ASSERT_GT(ready.errors_job_ms, 7e-3) << "the first job took under 7 us";
  EXPECT_TRUE(edit.errors_pending);
  EXPECT_TRUE(edit.cut_kept);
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
