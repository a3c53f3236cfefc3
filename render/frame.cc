#include "render/frame.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <string>
#include <unordered_map>
#include <utility>

#include "render/progressive.h"
#include "render/single_volume.h"

namespace voltree::render {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}
double dot(const Vec3& a, const Vec3& b) { return a.x * b.x + a.y * b.y + a.z * b.z; }

}  // namespace

FramePipeline::~FramePipeline() { cancel_error_job(); }

Result<std::unique_ptr<FramePipeline>> FramePipeline::Create(GlContext& context, const Store& store,
                                                             BlockSource& source,
                                                             const FramePipelineOptions& options) {
  // The options first, before any GL work (`voltree render` checks its flag before that).
  if (options.stream_blocks < 0) return Status::InvalidArgument("--stream-blocks must be >= 0");
  std::unique_ptr<FramePipeline> p(new FramePipeline());
  p->context_ = &context;
  p->store_ = &store;
  p->source_ = &source;
  p->options_ = options;
  const StoreMeta& meta = store.meta();
  p->geometry_ = VolumeGeometry{store.layout(), meta.spacing, meta.dtype, meta.value_min, meta.value_max};
  if (meta.orientation.present()) {  // placed in world space as a NIfTI viewer shows it
    p->geometry_.placed = true;
    p->geometry_.local_to_world = local_to_world_of(meta.orientation, meta.dims, meta.spacing);
  }
  ASSIGN_OR_RETURN(p->renderer_, Renderer::Create(context, p->geometry_, options.render));
  // The brick pool sized once for any cut (a cut never has more nodes than there are
  // leaves) within its budget: never regrown, and its atlas has one shape whatever came before.
  const Layout& layout = p->geometry_.layout;
  const int64_t leaves = layout.grid(layout.leaf_level()).count();
  // At most kDefaultPoolBytes up front (a GPU's budget may be tens of GB that a small cut
  // never needs); a larger cut grows it, up to the budget, once.
  const int64_t brick_bytes = layout.voxels_with_apron() * int64_t{texel_format(meta.dtype).gpu_bytes};
  const int64_t up_front = std::min({leaves, int64_t{p->renderer_->pool_limit()},
                                     std::max<int64_t>(kDefaultPoolBytes / brick_bytes, 1)});
  RETURN_IF_ERROR(p->renderer_->reserve(static_cast<int>(up_front)));
  p->errors_.resize(kErrorMetricCount);
  return p;
}

Status FramePipeline::set_transfer_function(const TransferFunction& tf) {
  tf_tables_ = TfTables::Build(tf, renderer_->options().tf_entries);
  RETURN_IF_ERROR(renderer_->set_transfer_function(tf_tables_));
  tf_set_ = true;
  ++tf_generation_;
  selector_errors_ = -1;
  if (selector_) selector_->set_transfer_function(tf_tables_);
  return Status::Ok();
}

Status FramePipeline::set_store(const Store& store, BlockSource& source, std::unique_ptr<ErrorModel> model) {
  const StoreMeta& meta = store.meta();
  const Layout& layout = store.layout();
  const Vec3& a = meta.spacing;
  const Vec3& b = geometry_.spacing;
  if (!(layout.dims() == geometry_.layout.dims()) || !(layout.block() == geometry_.layout.block()) ||
      meta.dtype != geometry_.dtype || a.x != b.x || a.y != b.y || a.z != b.z) {
    return Status::InvalidArgument("FramePipeline::set_store: the store's layout, type or spacing differ");
  }
  // Leases first: they pin blocks of the old source.
  leases_.clear();
  lease_cut_.clear();
  gpu_stand_ins_.clear();
  damaged_.clear();
  damage_ = Status::Ok();
  base_lease_.reset();
  coarse_lease_.reset();
  coarse_asked_ = false;
  store_ = &store;
  source_ = &source;
  // What points into the old model goes before it.
  cancel_error_job();
  for (CachedErrors& c : errors_) c = CachedErrors{};
  selector_.reset();
  kept_cut_ = {};
  model_ = std::move(model);
  selector_errors_ = -1;
  opacity_.reset();
  last_estimate_ = {};
  visibility_.clear();
  single_loaded_ = false;
  renderer_->forget_bricks();
  return Status::Ok();
}

std::unique_ptr<ErrorModel> FramePipeline::release_error_model() {
  cancel_error_job();
  kept_cut_ = {};
  for (CachedErrors& c : errors_) c = CachedErrors{};
  selector_.reset();
  selector_errors_ = -1;
  return std::move(model_);
}

Status FramePipeline::set_sampling_rate(double rate) { return renderer_->set_sampling_rate(rate); }

Status FramePipeline::ensure_selector() {
  if (!model_) {
    // Store-backed (issue 21): the per-node summary; the tables are read as the lazy
    // errors reach them, so a viewer's memory does not hold every node's tables.
    ASSIGN_OR_RETURN(ErrorModel model, ErrorModel::OpenCapped(*store_, options_.tables_cache_bytes));
    model_ = std::make_unique<ErrorModel>(std::move(model));
  }
  if (!selector_) {
    ASSIGN_OR_RETURN(LodSelector selector,
                     LodSelector::Create(*model_, geometry_.layout, geometry_.spacing));
    selector_.emplace(std::move(selector));
    selector_->set_transfer_function(tf_tables_);
  }
  return Status::Ok();
}

Status FramePipeline::ensure_errors(ErrorMetric metric, bool background, FrameReport* report) {
  const int m = static_cast<int>(metric);
  if (background && is_image_metric(metric)) {
    take_error_job(report);
    if (!errors_current(m)) {
      // Nothing selected yet: the data-space errors (no table read) stand in.
      if (selector_errors_ < 0) RETURN_IF_ERROR(ensure_errors(ErrorMetric::kMse, false, report));
      start_error_job(metric);
      report->errors_pending = true;
      return Status::Ok();
    }
  }
  CachedErrors& c = errors_[m];
  if (!c.lazy) {
    c.lazy = std::make_unique<LazyErrors>(*model_);
    // The TF first, so that the metric's bounds pass computes this TF's pair errors too.
    c.lazy->set_transfer_function(tf_tables_);
    c.lazy->set_pass_progress(options_.errors_pass_progress);
    c.lazy->set_metric(metric);
    c.lazy->set_pass_progress(nullptr);  // a copy (a background job) reports nothing
  }
  if (!errors_current(m)) {
    c.lazy->set_transfer_function(tf_tables_);
    c.generation = tf_generation_;
    c.valid = true;
    selector_errors_ = -1;
  }
  if (selector_errors_ != m) {
    selector_->set_lazy_errors(c.lazy.get());
    selector_errors_ = m;
  }
  return Status::Ok();
}

void FramePipeline::start_error_job(ErrorMetric metric) {
  const int m = static_cast<int>(metric);
  if (error_job_ && error_job_->metric == m && error_job_->generation == tf_generation_) return;
  // An older TF's (a drag goes on) or another metric's. The tables being read into the
  // cache go on: the new job's branch and bound reads the same ones (its bounds prune the
  // same subtrees), so on a second core they arrive sooner.
  cancel_job_alone();
  auto job = std::make_unique<ErrorJob>();
  job->metric = m;
  job->generation = tf_generation_;
  job->edit = errors_[m].lazy != nullptr;
  // The copy is made here, on the drawing thread, which goes on using the original.
  auto lazy = errors_[m].lazy ? std::make_unique<LazyErrors>(*errors_[m].lazy) : std::make_unique<LazyErrors>(*model_);
  lazy->set_cancel(&job->cancel);
  const std::atomic<bool>* cancel = &job->cancel;
  std::atomic<int64_t>* compute_us = &job->compute_us;
  std::packaged_task<std::unique_ptr<LazyErrors>()> task(
      [lazy = std::move(lazy), metric, tf = tf_tables_, cancel, compute_us]() mutable {
        const auto t0 = Clock::now();
        // The TF first: the first use of the metric builds its X here, and that pass over
        // the tables then computes this TF's pair errors too, so the branch and bound reads none.
        lazy->set_transfer_function(tf);
        lazy->set_metric(metric);
        lazy->normaliser();  // the branch and bound over the tree: the bulk of it
        lazy->set_cancel(nullptr);
        if (cancel->load()) lazy.reset();
        compute_us->store(std::chrono::duration_cast<std::chrono::microseconds>(Clock::now() - t0).count());
        return std::move(lazy);
      });
  job->result = task.get_future();
  // The callback comes once the result is ready, so a viewer it wakes finds errors_ready().
  job->thread = std::thread([task = std::move(task), cancel, done = options_.errors_done]() mutable {
    task();
    if (done && !cancel->load()) done();
  });
  error_job_ = std::move(job);
}

bool FramePipeline::errors_ready() const {
  return error_job_ && error_job_->result.wait_for(std::chrono::seconds(0)) == std::future_status::ready;
}

bool FramePipeline::warming_tables() const {
  return warm_job_ && warm_job_->done.wait_for(std::chrono::seconds(0)) != std::future_status::ready;
}

void FramePipeline::take_error_job(FrameReport* report) {
  if (!errors_ready()) return;
  std::unique_ptr<LazyErrors> lazy = error_job_->result.get();
  const int m = error_job_->metric;
  const uint64_t generation = error_job_->generation;
  // An edit's job (from the metric's errors of an older TF): a metric's first also builds
  // its bounds or first touches the tables, once.
  if (lazy) report->errors_job_ms = error_job_->compute_us.load() / 1e3;
  if (lazy && error_job_->edit) {
    last_job_ms_ = report->errors_job_ms;
  } else if (lazy && last_job_ms_ < 0) {
    last_job_ms_ = report->errors_job_ms / options_.first_job_per_edit;
  }
  error_job_.reset();
  CachedErrors& c = errors_[m];
  // A synchronous frame may have computed this TF's (or a newer one's) meanwhile.
  if (!lazy || (c.lazy && c.valid && c.generation >= generation)) return;
  std::unique_ptr<LazyErrors> old = std::move(c.lazy);
  c.lazy = std::move(lazy);
  c.generation = generation;
  c.valid = true;
  if (selector_errors_ == m) selector_->set_lazy_errors(c.lazy.get());  // before `old` goes
  std::vector<int32_t> spared = c.lazy->tables_the_pass_spared();
  if (spared.empty()) return;
  cancel_warm_job();  // another metric's first pass: its list is done with or half read
  auto warm = std::make_unique<WarmJob>();
  const std::atomic<bool>* cancel = &warm->cancel;
  warm->done = std::async(std::launch::async, [model = model_.get(), spared = std::move(spared), cancel] {
    model->read_tables_into_cache(spared, cancel, ErrorModel::PassThreads());
  });
  warm_job_ = std::move(warm);
}

void FramePipeline::cancel_error_job() {
  cancel_warm_job();
  cancel_job_alone();
}

void FramePipeline::cancel_warm_job() {
  if (!warm_job_) return;
  warm_job_->cancel = true;
  warm_job_->done.wait();  // within one table's read
  warm_job_.reset();
}

void FramePipeline::cancel_job_alone() {
  if (!error_job_) return;
  error_job_->cancel = true;
  error_job_->result.wait();  // within a node's evaluation or a table of X's pass
  error_job_.reset();
}

Status FramePipeline::ensure_opacity_volume() {
  if (opacity_ && opacity_generation_ == tf_generation_) return Status::Ok();
  const Layout& layout = geometry_.layout;
  const int vlevel = default_visibility_level(layout);
  ASSIGN_OR_RETURN(std::unique_ptr<Lease> lease, source_->acquire(layout.level_nodes(vlevel)));
  RETURN_IF_ERROR(take_damage(*lease, lease->wait_all(options_.wait)));
  // A damaged block of the level is taken as transparent there: the estimate sees through it.
  ASSIGN_OR_RETURN(OpacityVolume volume,
                   make_opacity_volume(layout, geometry_.spacing, vlevel, lease->ready(), tf_tables_,
                                       /*missing_transparent=*/!lease->failed().empty()));
  opacity_.emplace(std::move(volume));
  opacity_generation_ = tf_generation_;
  if (!gpu_visibility_) {
    ASSIGN_OR_RETURN(gpu_visibility_, GpuVisibility::Create(*context_));
  }
  return Status::Ok();
}

Status FramePipeline::estimate_visibility(const FrameRequest& rq, FrameReport* report) {
  const auto t_visibility = Clock::now();
  RETURN_IF_ERROR(ensure_opacity_volume());
  VisibilityOptions vis_options = options_.visibility;
  int vw = rq.width, vh = rq.height;
  if (rq.visibility_width > 0 && rq.visibility_height > 0) {
    vis_options.max_resolution = 0;
    vw = rq.visibility_width;
    vh = rq.visibility_height;
  }
  const Camera vcamera = geometry_.camera(rq.view, vw, vh);
  report->visibility_used = true;
  if (rq.progressive && visibility_reusable(rq, vcamera)) {
    report->visibility_reused = true;
    report->visibility_ms = ms_since(t_visibility);
    return Status::Ok();
  }
  if (rq.progressive) vis_options.front_fraction = std::clamp(rq.front_fraction, 0.05, 1.0);
  // A full estimate starts afresh (as `voltree render`); a front part takes the ν behind it
  // from the last estimate of this TF (VisibilityField: one estimate back).
  if (vis_options.front_fraction >= 1.0 || !last_estimate_.valid || last_estimate_.generation != tf_generation_) {
    visibility_.clear();
  }
  // The tables only (issue 21): ν is evaluated when the selection reaches a node.
  const Status estimated = gpu_visibility_->estimate(vcamera, *opacity_, vis_options, &visibility_);
  if (!estimated.ok()) {
    last_estimate_ = {};
    return estimated;
  }
  last_estimate_ = {true, vis_options.front_fraction >= 1.0, rq.view, vw, vh, tf_generation_, vcamera.forward()};
  report->visibility_ms = ms_since(t_visibility);
  return Status::Ok();
}

// The paper's reuse: the last estimate stands while the view turned less than θ (scaled by
// the distance, so zooming in re-estimates sooner; a pan or zoom re-estimates). With θ = 0
// only an exact repeat of the last full estimate is reused (a still view refining).
bool FramePipeline::visibility_reusable(const FrameRequest& rq, const Camera& vcamera) const {
  const LastEstimate& e = last_estimate_;
  if (!e.valid || e.generation != tf_generation_ || e.width != vcamera.width() ||
      e.height != vcamera.height() || !visibility_.valid()) {
    return false;
  }
  const bool same_place = e.view.zoom == rq.view.zoom && e.view.pan_x == rq.view.pan_x &&
                          e.view.pan_y == rq.view.pan_y;
  if (rq.visibility_theta_deg <= 0) {
    return e.full && e.view == rq.view;
  }
  if (!same_place) return false;
  const double c = std::clamp(dot(vcamera.forward(), e.forward), -1.0, 1.0);
  const double angle = std::acos(c) * 180.0 / std::numbers::pi;
  // The eye's distance is the distance at zoom 1 over the zoom (render/camera.h).
  const double theta = rq.visibility_theta_deg * std::min(1.0, 1.0 / rq.view.zoom);
  return angle < theta;
}

Result<size_t> FramePipeline::poll_arrivals() {
  size_t arrived = 0;
  for (auto& lease : leases_) {
    const size_t before = lease->ready().size();
    auto n = lease->poll();
    if (n.ok()) {
      arrived += *n;
      continue;
    }
    // A lease with a damaged block reports it on every poll from then on, with what
    // arrived taken in all the same: count that, and a damaged block new to this pipeline
    // as an arrival too (the next frame's cut keeps clear of it).
    bool found = false;
    RETURN_IF_ERROR(take_damage(*lease, n.status(), &found));
    arrived += lease->ready().size() - before + (found ? 1 : 0);
  }
  // The viewer polls instead of drawing while nothing arrives: a stalled cut is noticed here.
  (void)release_stalled_stand_ins();
  return arrived;
}

// Two viewers whose kept cuts together fill the daemon's lease capacity, and whose new cuts
// each need more than is free, would wait for each other for as long as their cameras stay
// (daemon/README.md, "Capacity": a waiting request holds nothing, and the daemon admits
// only what fits). A new cut that has received nothing at all since it was acquired, over
// kStallPolls polls and kStallTime, is taken to wait: the older cuts' leases are released
// (the base lease stays, so every block keeps a stand-in), which makes room for it or for
// the other viewer's. A cut the daemon admitted gets its resident blocks with the reply and
// its first rebuilt one within a rebuild, so on an idle daemon the newest lease is never
// empty this long: a single viewer keeps its stand-ins while its camera moves. A local
// source has no capacity to wait for (a slow rebuild is no reason to drop stand-ins).
bool FramePipeline::release_stalled_stand_ins() {
  if (leases_.size() < 2 || std::string(source_->kind()) != "daemon") return false;
  const Lease& newest = *leases_.back();
  if (!newest.ready().empty() || newest.pending() == 0) return false;
  ++newest_empty_polls_;
  if (newest_empty_polls_ < kStallPolls || Clock::now() - newest_acquired_ < kStallTime) return false;
  // Their bricks stay in the GPU pool while nothing evicts them: they go on standing in.
  for (auto it = leases_.begin(); it != leases_.end() - 1; ++it) {
    for (const BlockView& v : (*it)->ready()) gpu_stand_ins_.insert(v.id);
  }
  leases_.erase(leases_.begin(), leases_.end() - 1);
  ++stalled_releases_;
  return true;
}

// Progressive mode: the blocks of `cut` resident now, stand-ins for the rest, and a
// request for the rest that does not wait.
Result<std::vector<BlockView>> FramePipeline::resident_cut(const std::vector<NodeId>& cut,
                                                           FrameReport* report) {
  const Layout& layout = geometry_.layout;
  if (!base_lease_) {
    // Once: the coarse levels, a few small blocks, so that every block has a stand-in.
    std::vector<NodeId> base;
    for (int l = 0; l <= default_visibility_level(layout); ++l) {
      const std::vector<NodeId> nodes = layout.level_nodes(l);
      base.insert(base.end(), nodes.begin(), nodes.end());
    }
    ASSIGN_OR_RETURN(base_lease_, source_->acquire(base));
    RETURN_IF_ERROR(take_damage(*base_lease_, base_lease_->wait_all(options_.wait)));
  }
  if (coarse_lease_) RETURN_IF_ERROR(take_damage(*coarse_lease_, coarse_lease_->poll().status()));
  for (auto& lease : leases_) RETURN_IF_ERROR(take_damage(*lease, lease->poll().status()));
  if (leases_.empty() || cut != lease_cut_) {
    ASSIGN_OR_RETURN(std::unique_ptr<Lease> lease, source_->acquire(cut));
    report->new_lease = true;
    report->hits = static_cast<int>(lease->ready().size());
    report->requested = static_cast<int>(lease->pending());
    leases_.push_back(std::move(lease));
    lease_cut_ = cut;
    if (!coarse_asked_) {
      coarse_asked_ = true;
      // After the first cut's lease, so that a source that serves the newest lease first
      // (storage/background_block_source.h) sends these few blocks before that cut's.
      // The levels below the base, up to kCoarseStandInBlocks blocks in all and an eighth of what
      // one lease of the source may hold (they are pinned beside the cuts), not waited for:
      // with 32³ blocks the visibility level is the root alone, so until they arrive one
      // block stands in for a whole missing cut (the first cut, a new TF's).
      const size_t batch = source_->max_batch_blocks();
      const size_t room = batch > 0 ? std::min(kCoarseStandInBlocks, batch / 8) : kCoarseStandInBlocks;
      std::vector<NodeId> coarse;
      size_t total = base_lease_->ready().size() + base_lease_->pending();
      for (int l = default_visibility_level(layout) + 1; l < layout.levels(); ++l) {
        const std::vector<NodeId> nodes = layout.level_nodes(l);
        if (total + nodes.size() > room) break;
        coarse.insert(coarse.end(), nodes.begin(), nodes.end());
        total += nodes.size();
      }
      if (!coarse.empty()) {
        ASSIGN_OR_RETURN(coarse_lease_, source_->acquire(coarse));
      }
    }
    newest_acquired_ = Clock::now();
    newest_empty_polls_ = 0;
    // The last few cuts' blocks stand in while the camera moves; older ones are released.
    constexpr size_t kKeptLeases = 3;
    if (leases_.size() > kKeptLeases) leases_.erase(leases_.begin(), leases_.end() - kKeptLeases);
  } else {
    report->stand_ins_released = release_stalled_stand_ins();
  }
  if (leases_.back()->pending() == 0) {
    // The newest has all it asked for.
    if (leases_.size() > 1) leases_.erase(leases_.begin(), leases_.end() - 1);
    gpu_stand_ins_.clear();
  }
  std::unordered_map<NodeId, BlockView> resident;
  resident.reserve(cut.size() * 2);
  for (const BlockView& v : base_lease_->ready()) resident.emplace(v.id, v);
  if (coarse_lease_) {
    for (const BlockView& v : coarse_lease_->ready()) resident.emplace(v.id, v);
  }
  for (const auto& lease : leases_) {
    for (const BlockView& v : lease->ready()) resident.emplace(v.id, v);
  }
  StandInCut drawable = stand_in_cut(layout, cut, resident);
  // After a stall release: the released cuts' bricks still in the GPU pool, as views
  // without voxels (drawn from their slots, BrickPool::make_resident), where the frame is
  // drawn in one pass (a later pass's uploads could evict them first).
  const BrickPool* pool = renderer_->pool();
  if (!gpu_stand_ins_.empty() && pool != nullptr && drawable.missing > 0) {
    std::unordered_map<NodeId, BlockView> with_gpu = resident;
    for (NodeId id : gpu_stand_ins_) {
      if (with_gpu.contains(id) || !pool->resident(id)) continue;
      BlockView v;
      v.id = id;
      v.dtype = geometry_.dtype;
      v.dims = pool->brick();
      v.level = id.level();
      v.world_box = layout.world_box(id);
      with_gpu.emplace(id, v);
    }
    StandInCut more = stand_in_cut(layout, cut, with_gpu);
    if (more.draw.size() <= static_cast<size_t>(pool->capacity())) drawable = std::move(more);
  }
  report->missing = drawable.missing;
  report->stand_ins = drawable.stand_ins;
  report->complete = drawable.missing == 0;
  return std::move(drawable.draw);
}

bool FramePipeline::KeptCut::matches(const FrameRequest& rq) const {
  // A moving frame (drawn at a reduced scale: a TF drag) may have a smaller budget, to draw
  // sooner; the kept cut is drawn at its scale all the same.
  const bool budget_fits = budget == rq.budget || (rq.draw_scale < 1.0 && rq.budget > 0 && rq.budget < budget);
  return valid && rq.progressive && rq.cut == nullptr && view == rq.view && width == rq.width &&
         height == rq.height && budget_fits && reading == rq.reading;
}

Status FramePipeline::take_damage(const Lease& lease, Status s, bool* found) {
  if (found) *found = false;
  if (s.ok() || !s.IsCorruption() || lease.failed().empty()) return s;
  if (damage_.ok()) damage_ = s;
  for (NodeId n : lease.failed()) {
    if (damaged_.insert(n).second && found) *found = true;
  }
  return Status::Ok();
}

Result<std::vector<NodeId>> FramePipeline::select_cut(const FrameRequest& rq, FrameReport* report) {
  ASSIGN_OR_RETURN(std::vector<NodeId> chosen, choose_cut(rq, report));
  return keep_clear_of_damage(chosen, report);
}

std::vector<NodeId> FramePipeline::keep_clear_of_damage(const std::vector<NodeId>& chosen, FrameReport* report) const {
  if (damaged_.empty()) return chosen;
  const Layout& layout = geometry_.layout;
  DamageAvoided clear = around_damage(layout, chosen, damaged_);
  report->damaged = clear.replaced + clear.lost;
  report->blocks_per_level.assign(layout.levels(), 0);
  report->level = 0;
  for (NodeId n : clear.cut) {
    ++report->blocks_per_level[n.level()];
    report->level = std::max(report->level, n.level());
  }
  return std::move(clear.cut);
}

Result<std::vector<NodeId>> FramePipeline::choose_cut(const FrameRequest& rq, FrameReport* report_out) {
  if (!tf_set_) return Status::InvalidArgument("FramePipeline: no transfer function set");
  if (rq.budget < 0) return Status::InvalidArgument("--budget must be >= 0");
  const Layout& layout = geometry_.layout;
  FrameReport& report = *report_out;
  report.blocks_per_level.assign(layout.levels(), 0);
  report.level = layout.leaf_level();
  const Camera camera = geometry_.camera(rq.view, rq.width, rq.height);
  std::vector<NodeId> cut;
  if (rq.cut != nullptr) {
    cut = *rq.cut;
    report.level = 0;
    for (NodeId n : cut) {
      ++report.blocks_per_level[n.level()];
      report.level = std::max(report.level, n.level());
    }
  } else if (rq.budget == 0) {
    // Full resolution: the whole leaf level, as before LOD selection.
    cut = layout.level_nodes(report.level);
    report.blocks_per_level[report.level] = static_cast<int>(cut.size());
  } else {
    const auto t_errors = Clock::now();
    RETURN_IF_ERROR(ensure_selector());
    RETURN_IF_ERROR(ensure_errors(rq.reading.error, rq.progressive, &report));
    report.errors_ms = ms_since(t_errors);
    if (report.errors_pending && last_job_ms_ >= options_.keep_cut_after_job_ms && kept_cut_.matches(rq)) {
      // Only the TF changed: its colours are drawn on the last ready errors' cut, whose
      // blocks are resident. A cut selected now (stale errors, a visibility estimate of the
      // new TF) would ask for blocks the pending errors' cut replaces, and both would take
      // the cores from the job computing those errors. Where jobs are quick
      // (FramePipelineOptions::keep_cut_after_job_ms) the stale cut is selected: it
      // overlaps the next one, so its blocks arrive early.
      report.cut_kept = true;
      report.blocks_per_level = kept_cut_.blocks_per_level;
      report.level = kept_cut_.level;
      return kept_cut_.nodes;
    }
    // Visibility (render/visibility.h): the low-resolution level composited on the GPU, its
    // tables kept; ν of a node evaluated when the refinement reaches it (prioritise_ms).
    const bool visibility = rq.reading.visibility;
    if (visibility) RETURN_IF_ERROR(estimate_visibility(rq, &report));
    const auto t_prioritise = Clock::now();
    LodCut lod = visibility ? selector_->select(camera, rq.reading, visibility_, rq.budget)
                            : selector_->select(camera, rq.reading, nullptr, rq.budget);
    report.prioritise_ms = ms_since(t_prioritise);
    // A table the selection read was damaged: this frame's errors are not the store's.
    RETURN_IF_ERROR(model_->status());
    if (visibility && !report.visibility_reused && rq.publish_visibility &&
        std::string(source_->kind()) == "daemon") {
      // Prefetch hints for the daemon: the cut's visibility (its nodes only).
      std::vector<std::pair<NodeId, float>> published;
      published.reserve(lod.nodes.size());
      for (NodeId n : lod.nodes) {
        Vec3 lo, hi;
        selector_->physical_box(selector_->index_of(n), &lo, &hi);
        published.emplace_back(n, visibility_.nu(lo, hi));
      }
      RETURN_IF_ERROR(source_->publish_visibility(published));
    }
    cut = std::move(lod.nodes);
    report.blocks_per_level = lod.blocks_per_level;
    report.level = 0;
    for (int l = 0; l < layout.levels(); ++l) {
      if (report.blocks_per_level[l] > 0) report.level = l;
    }
    if (rq.progressive && !report.errors_pending)
      kept_cut_ = {true, rq.view, rq.width, rq.height, rq.budget, rq.reading, cut, report.blocks_per_level, report.level};
  }
  return cut;
}

size_t FramePipeline::stream_batch() const {
  // The source's bound, the knob, and the brick pool: a part larger than the pool would be
  // drawn in two passes, the second mostly empty.
  size_t batch = static_cast<size_t>(renderer_->pool_limit());
  if (const size_t bound = source_->max_batch_blocks(); bound > 0) batch = std::min(batch, bound);
  if (options_.stream_blocks > 0) batch = std::min(batch, static_cast<size_t>(options_.stream_blocks));
  return std::max<size_t>(batch, 1);
}

// Front to back, so every ray meets the blocks of part k before those of part k + 1, and
// the renderer's target (premultiplied colour and opacity in floats) carries the
// compositing and the early ray termination from part to part. The next part is acquired
// before this one is drawn (a daemon rebuilds it meanwhile), so at most two leases are held.
Result<bool> FramePipeline::draw_streamed(const Camera& camera, const std::vector<NodeId>& cut, bool in_order,
                                          FrameReport* report) {
  // Sorted once: the LOD's cut comes front to back for this eye already (in_order).
  std::vector<NodeId> sorted;
  if (!in_order) sorted = renderer_->front_to_back(camera, cut);
  const std::vector<NodeId>& order = in_order ? cut : sorted;
  const size_t batch = stream_batch();
  double acquire_ms = 0;
  auto acquire_part = [&](size_t first) -> Result<std::unique_ptr<Lease>> {
    const auto t0 = Clock::now();
    const size_t n = std::min(batch, order.size() - first);
    const std::vector<NodeId> part(order.begin() + static_cast<std::ptrdiff_t>(first),
                                   order.begin() + static_cast<std::ptrdiff_t>(first + n));
    ASSIGN_OR_RETURN(std::unique_ptr<Lease> lease, source_->acquire(part));
    report->hits += static_cast<int>(lease->ready().size());
    report->requested += static_cast<int>(lease->pending());
    ++report->batches;
    acquire_ms += ms_since(t0);
    return lease;
  };
  RETURN_IF_ERROR(renderer_->begin_frame(camera));
  // As make_resident does for one call: the cut's resident bricks first, so the parts'
  // uploads evict bricks of other cuts first.
  renderer_->touch(order);
  report->new_lease = true;
  std::unique_ptr<Lease> lease;
  if (!order.empty()) {
    ASSIGN_OR_RETURN(lease, acquire_part(0));
  }
  for (size_t first = 0; lease; first += batch) {
    const auto t_wait = Clock::now();
    bool found = false;
    RETURN_IF_ERROR(take_damage(*lease, lease->wait_all(options_.wait), &found));
    acquire_ms += ms_since(t_wait);
    if (found) {
      report->acquire_ms += acquire_ms;  // every round of a frame drawn again around damage
      return true;  // drawn again around it (render)
    }
    std::unique_ptr<Lease> next;
    if (order.size() - first > batch) {
      ASSIGN_OR_RETURN(next, acquire_part(first + batch));
    }
    // The part's views arrive in no order: put back in the part's, which is front to back.
    std::unordered_map<NodeId, const BlockView*> by_id;
    by_id.reserve(lease->ready().size() * 2);
    for (const BlockView& v : lease->ready()) by_id.emplace(v.id, &v);
    std::vector<BlockView> views;
    views.reserve(by_id.size());
    const size_t n = std::min(batch, order.size() - first);
    for (size_t i = first; i < first + n; ++i) {
      auto it = by_id.find(order[i]);
      if (it == by_id.end()) continue;  // named twice in the cut: drawn once
      views.push_back(*it->second);
      by_id.erase(it);
    }
    ASSIGN_OR_RETURN(const FrameStats part, renderer_->draw_more(camera, views, /*in_order=*/true));
    report->stats.add(part);
    lease = std::move(next);  // releases the part just drawn
  }
  report->acquire_ms += acquire_ms;
  return false;
}

Result<FrameReport> FramePipeline::render(const FrameRequest& request) {
  if (!tf_set_) return Status::InvalidArgument("FramePipeline: no transfer function set");
  if (request.width <= 0 || request.height <= 0) return Status::InvalidArgument("FramePipeline: empty image");
  if (request.budget < 0) return Status::InvalidArgument("--budget must be >= 0");
  const auto t_start = Clock::now();
  const Layout& layout = geometry_.layout;
  FrameReport report;
  // A progressive frame (the viewer) never waits, so it is not streamed: it holds its cut's
  // lease (and the last cuts', as stand-ins) for as long as the view stays. Its cut may use
  // what a streaming frame's two parts use together, 2 × max_batch_blocks() (voltreed: the
  // connection's batch, SegmentView::batch_blocks(), three quarters of its share of the
  // lease capacity); a larger budget (or every leaf) is cut down to that many blocks, and
  // the report says so.
  FrameRequest rq = request;
  if (rq.progressive && rq.cut == nullptr && !rq.single_texture) {
    const size_t bound = 2 * source_->max_batch_blocks();
    const int64_t asked = rq.budget > 0 ? rq.budget : layout.grid(layout.leaf_level()).count();
    if (bound > 0 && asked > static_cast<int64_t>(bound)) {
      rq.budget = static_cast<int64_t>(bound);
      report.budget_capped = rq.budget;
    }
  }
  report.blocks_per_level.assign(layout.levels(), 0);
  report.level = layout.leaf_level();
  const double scale = std::clamp(rq.draw_scale, 1e-3, 1.0);
  report.draw_width = std::max(1, static_cast<int>(std::lround(rq.width * scale)));
  report.draw_height = std::max(1, static_cast<int>(std::lround(rq.height * scale)));
  const Camera draw_camera = geometry_.camera(rq.view, report.draw_width, report.draw_height);

  std::vector<NodeId> chosen, cut;
  if (rq.single_texture) {
    cut = layout.level_nodes(report.level);
    report.blocks_per_level[report.level] = static_cast<int>(cut.size());
  } else {
    ASSIGN_OR_RETURN(chosen, choose_cut(rq, &report));
    cut = keep_clear_of_damage(chosen, &report);
  }
  // The LOD's cut is front to back for the selection camera's eye (select_cut); the draw's
  // camera has that eye unless draw_scale's rounding changed the aspect ratio.
  const Vec3 select_eye = geometry_.camera(rq.view, rq.width, rq.height).eye();
  const Vec3& draw_eye = draw_camera.eye();
  // A parent standing in for damaged blocks sits where the first of them was: sorted afresh.
  bool in_order = rq.cut == nullptr && rq.budget > 0 && report.damaged == 0 && select_eye.x == draw_eye.x &&
                  select_eye.y == draw_eye.y && select_eye.z == draw_eye.z;

  const auto t_blocks = Clock::now();
  if (rq.single_texture) {
    if (!single_loaded_) {
      RETURN_IF_ERROR(load_single_volume(*renderer_, *source_, options_.wait));
      single_loaded_ = true;
    }
    report.acquire_ms = ms_since(t_blocks);
    ASSIGN_OR_RETURN(report.stats, renderer_->draw_single(draw_camera));
  } else if (rq.progressive) {
    ASSIGN_OR_RETURN(std::vector<BlockView> drawn, resident_cut(cut, &report));
    report.acquire_ms = ms_since(t_blocks);
    ASSIGN_OR_RETURN(report.stats, renderer_->draw(draw_camera, drawn));
  } else {
    // A part that names a damaged block not known before stops the frame: it is drawn again
    // with that block's parent standing in. Each round learns at least one more block, and
    // a parent fails only if it is damaged too, so the rounds are bounded by the depth.
    for (int round = 0;; ++round) {
      ASSIGN_OR_RETURN(const bool damage_found, draw_streamed(draw_camera, cut, in_order, &report));
      if (!damage_found) break;
      if (round >= layout.levels()) return damage_;
      cut = keep_clear_of_damage(chosen, &report);
      report.stats = FrameStats{};
      report.hits = report.requested = report.batches = 0;
      in_order = false;  // the stand-ins are sorted afresh
    }
  }
  report.total_ms = ms_since(t_start);
  return report;
}

}  // namespace voltree::render
