// FramePipeline: the whole per-frame path of a viewer as one object (issue 15), used by
// `voltree render` (one frame), `voltree view` (one per redraw) and the in-process tools.
//
//   FramePipeline::Create(context, store, source, options)   once: geometry, renderer
//   set_transfer_function(tf)     per TF edit: TfTables sampled once, errors and the
//                                 visibility level's opacity rebuilt lazily
//   render(request)               per frame: visibility, LOD cut, blocks, draw (a cut of
//                                 any size: streamed through the source in bounded parts)
//   read_image()                  the last frame as an 8-bit image
//
// What is kept between frames: the GL context (the caller's), the renderer (its brick pool:
// bricks already resident are not uploaded again), the store's ErrorModel (opened once, at
// the first frame that needs it: store-backed, its tables read as the selection reaches
// them, storage/errors.h), the per-node errors per error metric (computed once per
// TF), the LodSelector, the visibility level's opacity volume (once per TF), the GPU
// visibility estimator and its last estimate's tables (VisibilityField: ν on demand). A
// frame is a pure function of (view, size, TF, budget, metric, visibility, render options)
// up to the rounding of the brick atlas's coordinates: where a brick sits in the atlas can
// change a few pixels by ΔE < 1 (tests/render/frame_test.cc).
//
// REQUIRES: the GlContext is current on the calling thread for every call and the
// destructor; `store` and `source` outlive the pipeline. One thread (the pipeline's own
// error job aside: progressive image errors, render/README.md).
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <future>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <unordered_set>
#include <vector>

#include "render/camera.h"
#include "render/gl_context.h"
#include "render/image.h"
#include "render/lod.h"
#include "render/renderer.h"
#include "render/visibility.h"
#include "storage/block_source.h"
#include "storage/errors.h"
#include "storage/lazy_errors.h"
#include "storage/status.h"
#include "storage/store.h"
#include "storage/tf_tables.h"
#include "storage/transfer_function.h"

namespace voltree::render {

struct FrameRequest {
  View view;
  int width = 512, height = 512;
  int64_t budget = 0;                 // blocks in the cut; 0: every leaf (full resolution)
  // The importance (render/lod.h); its visibility off: ν = 1 and no estimate is made.
  LodReading reading = reading_preset(LodMetric::kScreen);  // the measured best (docs/RESULTS.md)
  // An explicit cut, front to back, drawn in place of the LOD's (the oracle of `voltree
  // compare`); null: the LOD selects one.
  const std::vector<NodeId>* cut = nullptr;
  // The visibility estimate's camera: 0 = the image's size in tiles (VisibilityOptions);
  // otherwise exactly this size (and max_resolution 0).
  int visibility_width = 0, visibility_height = 0;
  bool single_texture = false;        // reference mode: the whole volume as one 3D texture
  // Prefetch hints to a daemon source: the cut's visibility (as `voltree render` does).
  bool publish_visibility = true;

  // Progressive mode (the viewer, issue 15 item 4): never waits for the source. The frame
  // draws the blocks resident now, the nearest resident ancestor standing in for one not
  // here yet (render/progressive.h); the next frame of the same cut takes in what arrived.
  bool progressive = false;
  // The draw at (width, height) × draw_scale, (0, 1]; the cut and the visibility are still
  // those of the full size, so that the cut does not change when the scale comes back to 1.
  double draw_scale = 1.0;
  // The paper's two visibility savings: no new estimate while the view direction turned
  // less than θ since the last one (0: a new estimate unless the view, size and TF are those
  // of the last full one), and the front part of the slices only (render/visibility.h).
  double visibility_theta_deg = 0;
  double front_fraction = 1.0;
};

// What a frame did, in the units `voltree render --json` prints.
struct FrameReport {
  int level = 0;                       // the finest level in the cut
  std::vector<int> blocks_per_level;   // layout.levels() entries
  double errors_ms = 0;                // error model, errors and selector (0 when reused)
  double visibility_ms = 0;
  double prioritise_ms = 0;
  double acquire_ms = 0;               // the cut's blocks from the source
  FrameStats stats;                    // the renderer's: blocks, drawn, uploads, draw time
  double total_ms = 0;                 // the whole render() call
  bool visibility_used = false;
  bool visibility_reused = false;      // the last estimate kept (the view turned < θ)
  // The cut against the source: ready at acquire (resident in its cache: a daemon's hits),
  // asked for then, and in progressive mode the blocks not drawn themselves this frame.
  int hits = 0;
  int requested = 0;
  bool new_lease = false;              // this frame acquired its cut (otherwise polled it)
  int missing = 0;
  int stand_ins = 0;
  // Progressive: the image errors of this TF and metric are being computed off the drawing
  // thread (FramePipeline::errors_ready), and this frame's cut was selected by the last
  // errors that were ready (the metric's under an older TF, or mse's at the first frame).
  bool errors_pending = false;
  // Progressive, errors pending: this frame drew the cut of the last frame whose errors were
  // ready, because only the TF changed since (the same view, size, budget and reading): no
  // selection, no visibility estimate and no blocks asked for a cut the pending errors will
  // replace, so that computing them has the cores (FramePipeline::select_cut).
  bool cut_kept = false;
  // Progressive: this frame took the image errors a background job computed, in this many
  // ms (0: it took none).
  double errors_job_ms = 0;
  // Progressive: this frame released the older cuts' leases because the newest had received
  // nothing for a while (it waits at the daemon for room: FramePipeline::stalled_releases).
  bool stand_ins_released = false;
  bool complete = true;                // every block of the cut drawn at its own level
  int draw_width = 0, draw_height = 0; // the drawn image (the request's size × draw_scale)
  // Streaming (not progressive): the leases the cut was acquired and drawn in, front to
  // back (1 while it fits one; FramePipelineOptions::stream_blocks, BlockSource::max_batch_blocks).
  int batches = 0;
  // Progressive: the budget the frame was cut down to because its cut would not fit one
  // lease of the source, 2 × BlockSource::max_batch_blocks() (0: not capped). The viewer
  // says so; `voltree render` streams.
  int64_t budget_capped = 0;
  // Blocks of the selected cut the frame did not draw themselves because they are damaged
  // or lie under a damaged block (FramePipeline::damaged): their parents stood in, one level
  // coarser (or, under a damaged root, nothing).
  int damaged = 0;
  double render_ms() const { return (stats.upload_seconds + stats.draw_seconds) * 1e3; }
};

struct FramePipelineOptions {
  RenderOptions render;
  VisibilityOptions visibility;
  std::chrono::milliseconds wait{std::chrono::minutes(10)};  // per lease
  // The brick pool (its budget is render.pool_bytes) is reserved at creation for
  // min(leaves, Renderer::pool_limit(), kDefaultPoolBytes of bricks) blocks (no cut has more
  // nodes than there are leaves), so on llvmpipe (whose budget is kDefaultPoolBytes) it is
  // never regrown (which would drop every resident brick) and its atlas has the same shape
  // whatever the frames before were; on a GPU a larger cut grows it once, up to the budget.
  // A cut larger than the pool at its budget is streamed in parts of at most pool_limit().
  // The most blocks one lease of a frame holds; 0: the source's max_batch_blocks() (the
  // daemon's cache share, the local source's cache), and never more than the brick pool
  // holds. A cut with more is streamed: acquired
  // in front-to-back parts of this size, the next one acquired while one is drawn, each
  // drawn under the parts before it and released (`--stream-blocks`, a tuning and test knob).
  int64_t stream_blocks = 0;
  // The most the image errors' table cache grows to (`--tables-cache`; 0: the default of
  // ErrorModel::DefaultCacheMaxBytes). The data-space errors and `screen` read no table.
  int64_t tables_cache_bytes = 0;
  // The image errors' first pass over every table (a metric's first use; a blocking frame's
  // own, not the viewer's background job's) reports its progress here, from its threads
  // one at a time (LazyErrors::set_pass_progress). Empty: nothing reported.
  std::function<void(int64_t done, int64_t total)> errors_pass_progress;
  // Called from the background job's thread when the image errors it computed are ready
  // (errors_ready() turns true): a viewer that waits for events is woken (glfwPostEmptyEvent)
  // instead of polling. Empty: nothing called.
  std::function<void()> errors_done;
  // While an edit's image errors are pending, a frame that changed nothing else draws the
  // last ready errors' cut again (FrameReport::cut_kept) when the last edit's job computed
  // at least this long. A cut selected by the stale errors asks for blocks most of which
  // the next cut has too, so they arrive early; that pays while the jobs are short (rm
  // 2048³ on 2 vCPUs: 55–99 ms an edit), and costs more than it gives when they are long
  // (rm 4096³: 276–350 ms), docs/BENCHMARKS.md.
  double keep_cut_after_job_ms = 150;
  // Before any edit's job, the first edit goes by the metric's first job divided by this:
  // that job also builds the bounds or first touches the tables, and took 6.9× (rm 2048³:
  // 628 against 91 ms) and 7.7× (rm 4096³: 2,639 against 344 ms) the first edit's.
  double first_job_per_edit = 7;
};

class FramePipeline {
 public:
  // Errors: the renderer's (shaders, options).
  static Result<std::unique_ptr<FramePipeline>> Create(GlContext& context, const Store& store,
                                                       BlockSource& source,
                                                       const FramePipelineOptions& options = {});
  ~FramePipeline();

  // `tf` in the store's stored units (TransferFunction::in_stored_units).
  Status set_transfer_function(const TransferFunction& tf);
  // Another store of the same geometry, e.g. the next step of a time series: what came
  // from the old store's tables or voxels (error model, selector, errors, the visibility
  // level's opacity, the leases, the resident bricks) is dropped; the GL objects, the brick
  // pool's atlas and the transfer function are kept. `store` and `source` outlive the
  // pipeline (or the next set_store). `model`: `store`'s ErrorModel when the caller loaded
  // it already (in the background, say), else null: loaded at the first frame that needs it.
  // Errors: InvalidArgument when the layout, the type or the spacing differ.
  Status set_store(const Store& store, BlockSource& source, std::unique_ptr<ErrorModel> model = nullptr);
  // The current store's ErrorModel, handed over (null when not loaded yet): a caller that
  // goes back to this store later gives it back to set_store. The next frame that needs
  // it loads it again.
  std::unique_ptr<ErrorModel> release_error_model();
  // The cut of the last progressive frame (what a prefetch for a neighbouring step asks for).
  const std::vector<NodeId>& last_cut() const { return lease_cut_; }
  const TfTables& tf_tables() const { return tf_tables_; }

  // One frame. REQUIRES: a transfer function was set. Errors: the source's (a lost daemon:
  // Unavailable), the error model's, the renderer's. A block the source cannot rebuild
  // (damaged data: Lease::failed) is no error: it and what lies under it are drawn from the
  // parent above them, one level coarser, from then on (damaged(), FrameReport::damaged).
  Result<FrameReport> render(const FrameRequest& request);
  // The blocks the source could not rebuild so far, and the first of them in words (Ok
  // while there is none): the cuts keep clear of them (render/progressive.h, around_damage).
  const std::unordered_set<NodeId>& damaged() const { return damaged_; }
  const Status& damage() const { return damage_; }
  // The cut render() would draw for `request` (front to back for an LOD cut; an explicit
  // request.cut as given), without acquiring or drawing it; fills the report's cut fields
  // (level, blocks_per_level) and its errors, visibility and prioritise times. Sort-last
  // rendering (mpi/) selects once, splits the cut among ranks, and each rank renders its
  // part as an explicit cut. REQUIRES: not single_texture.
  Result<std::vector<NodeId>> select_cut(const FrameRequest& request, FrameReport* report);
  // Progressive mode: takes in the blocks that arrived since the last frame, without
  // drawing; returns how many (0: the next frame would draw the same). Like a frame, it
  // releases the older cuts' leases when the newest has waited for room (below).
  Result<size_t> poll_arrivals();
  // Progressive mode: how often the older cuts' leases were released because the newest cut
  // had received nothing for kStallPolls polls and kStallTime since it was acquired (it
  // waits at the daemon for room that those leases, or another viewer's, hold).
  static constexpr int kStallPolls = 3;
  static constexpr std::chrono::milliseconds kStallTime{500};
  int64_t stalled_releases() const { return stalled_releases_; }
  // Progressive mode: the image errors a frame reported pending are computed (the next
  // frame selects by them).
  bool errors_ready() const;
  // Whether the tables that the image errors' first pass spared are still being read into
  // the model's cache behind the frames (see warm_job_).
  bool warming_tables() const;
  // The last frame composited over the background.
  Result<Image> read_image() const { return renderer_->read_image(); }

  Renderer& renderer() { return *renderer_; }
  const VolumeGeometry& geometry() const { return geometry_; }
  const Layout& layout() const { return geometry_.layout; }
  BlockSource& source() { return *source_; }
  const Store& store() const { return *store_; }
  void set_shading(bool on) { renderer_->set_shading(on); }
  // Samples per voxel along the ray (>= 1); takes effect at the next frame.
  Status set_sampling_rate(double rate);
  double sampling_rate() const { return renderer_->options().sampling_rate; }

 private:
  FramePipeline() = default;
  Status ensure_selector();
  // background: a progressive frame, whose image errors (which read the store's tables:
  // seconds at millions of nodes, docs/BENCHMARKS.md) are computed by a job while the frame
  // selects by the last ones ready (report->errors_pending).
  Status ensure_errors(ErrorMetric metric, bool background, FrameReport* report);
  void start_error_job(ErrorMetric metric);
  void take_error_job(FrameReport* report);  // a finished job's errors into errors_
  void cancel_error_job();  // stops the job and the warm job, waits (before model_ changes)
  void cancel_warm_job();
  void cancel_job_alone();  // the error job only (a newer TF's replaces it)
  // select_cut before the damaged blocks are kept clear of.
  Result<std::vector<NodeId>> choose_cut(const FrameRequest& request, FrameReport* report);
  // `chosen` with the damaged blocks and what lies under them replaced by the parents above
  // them (around_damage); the report's damaged, blocks_per_level and level say so.
  std::vector<NodeId> keep_clear_of_damage(const std::vector<NodeId>& chosen, FrameReport* report) const;
  // A lease's verdict `s`, with a Corruption of damaged blocks taken in (their ids into
  // damaged_) rather than returned; *found (if given): whether it named a block not known
  // to be damaged before.
  Status take_damage(const Lease& lease, Status s, bool* found = nullptr);
  Status ensure_opacity_volume();
  Status estimate_visibility(const FrameRequest& rq, FrameReport* report);
  bool visibility_reusable(const FrameRequest& rq, const Camera& vcamera) const;
  Result<std::vector<BlockView>> resident_cut(const std::vector<NodeId>& cut, FrameReport* report);
  // The rule of stalled_releases(); true when it released leases now.
  bool release_stalled_stand_ins();
  // The blocks per lease of a streamed frame: the least of the brick pool's capacity, the
  // source's max_batch_blocks() and options_.stream_blocks.
  size_t stream_batch() const;
  // A non-progressive frame: the cut acquired and drawn in parts of stream_batch(), front to
  // back (in_order: `cut` is already, for this camera's eye; else it is sorted here). True
  // when a part named a damaged block not known before: the frame stopped there, to be
  // drawn again around it.
  Result<bool> draw_streamed(const Camera& camera, const std::vector<NodeId>& cut, bool in_order,
                             FrameReport* report);

  GlContext* context_ = nullptr;
  const Store* store_ = nullptr;
  BlockSource* source_ = nullptr;
  FramePipelineOptions options_;
  VolumeGeometry geometry_;
  std::unique_ptr<Renderer> renderer_;
  TfTables tf_tables_;
  bool tf_set_ = false;
  uint64_t tf_generation_ = 0;
  std::unique_ptr<ErrorModel> model_;
  std::optional<LodSelector> selector_;
  // Errors per ErrorMetric, for the TF of tf_generation_: computed on demand, for the nodes
  // the selection reaches (storage/lazy_errors.h); a TF edit only rebuilds the tables.
  struct CachedErrors {
    uint64_t generation = 0;
    bool valid = false;
    std::unique_ptr<LazyErrors> lazy;
  };
  std::vector<CachedErrors> errors_;
  bool errors_current(int metric) const {
    const CachedErrors& c = errors_[metric];
    return c.lazy && c.valid && c.generation == tf_generation_;
  }
  int selector_errors_ = -1;  // which ErrorMetric the selector holds (-1: none)
  // The errors of one metric and TF computed on another thread, from a copy of that
  // metric's errors (its X and the subtrees the edit left alone are kept) or afresh.
  struct ErrorJob {
    int metric = -1;
    uint64_t generation = 0;
    std::atomic<bool> cancel{false};
    std::future<std::unique_ptr<LazyErrors>> result;  // null when cancelled
    std::thread thread;  // computes `result`, then calls FramePipelineOptions::errors_done
    std::atomic<int64_t> compute_us{0};  // how long it computed
    bool edit = false;                    // from the metric's errors of an older TF
    ~ErrorJob() {
      if (thread.joinable()) thread.join();
    }
  };
  std::unique_ptr<ErrorJob> error_job_;
  // After a job whose evaluation took its pair errors from the metric's first bounds' pass
  // (which reads every table but keeps none), the tables it would have read are read into
  // the model's cache in the background (on ErrorModel::PassThreads threads, as the pass
  // ran), so that the next TF edit finds them as it did when
  // the first evaluation read them itself, before its cut could be shown. It goes on beside
  // a later TF's job, and is stopped before the model changes (cancel_error_job).
  struct WarmJob {
    std::atomic<bool> cancel{false};
    std::future<void> done;
  };
  std::unique_ptr<WarmJob> warm_job_;
  std::optional<OpacityVolume> opacity_;
  uint64_t opacity_generation_ = 0;
  std::unique_ptr<GpuVisibility> gpu_visibility_;
  // The last estimate's tables (and, after a front part, the one before): ν on demand for
  // the nodes the selection reaches, no array over every node (issue 21).
  VisibilityField visibility_;
  bool single_loaded_ = false;
  // The last visibility estimate (for the savings).
  struct LastEstimate {
    bool valid = false, full = false;  // full: front_fraction 1
    View view;
    int width = 0, height = 0;
    uint64_t generation = 0;
    Vec3 forward;
  };
  LastEstimate last_estimate_;
  // Progressive mode: the coarse levels (0 .. the visibility level), acquired once and waited
  // for, stand in for anything, and the next few levels (coarse_lease_) as they arrive; the
  // leases of the last cuts (newest last) keep what arrived for them resident until the
  // newest is complete, standing in for the new cut's blocks above or below them.
  std::unique_ptr<Lease> base_lease_;
  // The next coarse levels, up to kCoarseStandInBlocks blocks with the base, asked for with
  // it and not waited for: finer stand-ins as they arrive.
  static constexpr size_t kCoarseStandInBlocks = 80;  // levels 0..2 of 32³ blocks: 73
  std::unique_ptr<Lease> coarse_lease_;
  bool coarse_asked_ = false;
  std::vector<std::unique_ptr<Lease>> leases_;
  std::vector<NodeId> lease_cut_;  // the newest lease's cut
  // The last progressive cut selected by its own TF's errors, and what it was selected for:
  // drawn again while a TF's errors are pending and nothing else changed (cut_kept).
  struct KeptCut {
    bool valid = false;
    View view;
    int width = 0, height = 0;
    int64_t budget = 0;
    LodReading reading;
    std::vector<NodeId> nodes;
    std::vector<int> blocks_per_level;
    int level = 0;
    bool matches(const FrameRequest& rq) const;
  };
  KeptCut kept_cut_;
  // How long the last edit's job that was taken computed; before one, the first job's
  // estimate of it (FramePipelineOptions::first_job_per_edit); -1 before either.
  double last_job_ms_ = -1;
  std::chrono::steady_clock::time_point newest_acquired_{};
  int newest_empty_polls_ = 0;     // polls of the newest lease with nothing ready yet
  int64_t stalled_releases_ = 0;
  // The blocks of the leases a stall released: drawn from the GPU pool while it holds them
  // and the newest cut is not complete.
  std::unordered_set<NodeId> gpu_stand_ins_;
  // The blocks the source could not rebuild, and the first failure's words (damaged()).
  std::unordered_set<NodeId> damaged_;
  Status damage_;
};

}  // namespace voltree::render
