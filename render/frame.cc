#include "render/frame.h"

#include <algorithm>
#include <string>
#include <utility>

#include "render/single_volume.h"

namespace voltree::render {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

}  // namespace

FramePipeline::~FramePipeline() = default;

Result<std::unique_ptr<FramePipeline>> FramePipeline::Create(GlContext& context, const Store& store,
                                                             BlockSource& source,
                                                             const FramePipelineOptions& options) {
  std::unique_ptr<FramePipeline> p(new FramePipeline());
  p->context_ = &context;
  p->store_ = &store;
  p->source_ = &source;
  p->options_ = options;
  const StoreMeta& meta = store.meta();
  p->geometry_ = VolumeGeometry{store.layout(), meta.spacing, meta.dtype};
  ASSIGN_OR_RETURN(p->renderer_, Renderer::Create(context, p->geometry_, options.render));
  // The brick pool sized once for any cut (a cut never has more nodes than there are
  // leaves): never regrown, and its atlas has one shape whatever came before.
  const Layout& layout = p->geometry_.layout;
  const int64_t leaves = layout.grid(layout.leaf_level()).count();
  const int64_t brick_bytes = layout.voxels_with_apron() * int64_t{texel_format(meta.dtype).gpu_bytes};
  const int64_t slots = std::clamp<int64_t>(options.pool_bytes / std::max<int64_t>(brick_bytes, 1), 1, leaves);
  RETURN_IF_ERROR(p->renderer_->reserve(static_cast<int>(std::min<int64_t>(slots, 1 << 30))));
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

Status FramePipeline::set_sampling_rate(double rate) { return renderer_->set_sampling_rate(rate); }

Status FramePipeline::ensure_selector() {
  if (!model_) {
    ASSIGN_OR_RETURN(ErrorModel model, ErrorModel::Load(*store_));
    model_ = std::make_unique<ErrorModel>(std::move(model));
  }
  if (!selector_) {
    ASSIGN_OR_RETURN(LodSelector selector,
                     LodSelector::Create(*model_, geometry_.layout, geometry_.spacing));
    selector_.emplace(std::move(selector));
    selector_->set_transfer_function(tf_tables_);
    boxes_.resize(selector_->node_count());
    for (int64_t i = 0; i < selector_->node_count(); ++i) {
      selector_->physical_box(i, &boxes_[i].lo, &boxes_[i].hi);
    }
  }
  return Status::Ok();
}

Status FramePipeline::ensure_errors(ErrorMetric metric) {
  const int m = static_cast<int>(metric);
  CachedErrors& c = errors_[m];
  if (!c.valid || c.generation != tf_generation_) {
    model_->compute(tf_tables_, metric, &c.errors);
    c.generation = tf_generation_;
    c.valid = true;
    selector_errors_ = -1;
  }
  if (selector_errors_ != m) {
    selector_->set_errors(c.errors);
    selector_errors_ = m;
  }
  return Status::Ok();
}

Status FramePipeline::ensure_opacity_volume() {
  if (opacity_ && opacity_generation_ == tf_generation_) return Status::Ok();
  const Layout& layout = geometry_.layout;
  const int vlevel = default_visibility_level(layout);
  ASSIGN_OR_RETURN(std::unique_ptr<Lease> lease, source_->acquire(layout.level_nodes(vlevel)));
  RETURN_IF_ERROR(lease->wait_all(options_.wait));
  ASSIGN_OR_RETURN(OpacityVolume volume,
                   make_opacity_volume(layout, geometry_.spacing, vlevel, lease->ready(), tf_tables_));
  opacity_.emplace(std::move(volume));
  opacity_generation_ = tf_generation_;
  if (!gpu_visibility_) {
    ASSIGN_OR_RETURN(gpu_visibility_, GpuVisibility::Create(*context_));
  }
  return Status::Ok();
}

Result<FrameReport> FramePipeline::render(const FrameRequest& rq) {
  if (!tf_set_) return Status::InvalidArgument("FramePipeline: no transfer function set");
  if (rq.width <= 0 || rq.height <= 0) return Status::InvalidArgument("FramePipeline: empty image");
  if (rq.budget < 0) return Status::InvalidArgument("--budget must be >= 0");
  const auto t_start = Clock::now();
  const Layout& layout = geometry_.layout;
  FrameReport report;
  report.blocks_per_level.assign(layout.levels(), 0);
  report.level = layout.leaf_level();
  const Camera camera = Camera::Orbit(rq.view, geometry_.extent(), rq.width, rq.height);

  std::vector<NodeId> cut;
  if (rq.cut != nullptr && !rq.single_texture) {
    cut = *rq.cut;
    report.level = 0;
    for (NodeId n : cut) {
      ++report.blocks_per_level[n.level()];
      report.level = std::max(report.level, n.level());
    }
  } else if (rq.single_texture || rq.budget == 0) {
    // Full resolution: the whole leaf level, as before LOD selection.
    cut = layout.level_nodes(report.level);
    report.blocks_per_level[report.level] = static_cast<int>(cut.size());
  } else {
    const auto t_errors = Clock::now();
    RETURN_IF_ERROR(ensure_selector());
    RETURN_IF_ERROR(ensure_errors(rq.reading.error));
    report.errors_ms = ms_since(t_errors);
    // Visibility (render/visibility.h): the low-resolution level composited on the GPU.
    const float* visibility = nullptr;
    if (rq.reading.visibility) {
      const auto t_visibility = Clock::now();
      RETURN_IF_ERROR(ensure_opacity_volume());
      VisibilityOptions vis_options = options_.visibility;
      int vw = rq.width, vh = rq.height;
      if (rq.visibility_width > 0 && rq.visibility_height > 0) {
        vis_options.max_resolution = 0;
        vw = rq.visibility_width;
        vh = rq.visibility_height;
      }
      const Camera vcamera = Camera::Orbit(rq.view, geometry_.extent(), vw, vh);
      nu_.clear();  // a full estimate each frame (front_fraction 1), as `voltree render`
      RETURN_IF_ERROR(gpu_visibility_->estimate(vcamera, *opacity_, boxes_, vis_options, &nu_));
      visibility = nu_.data();
      report.visibility_ms = ms_since(t_visibility);
      report.visibility_used = true;
    }
    const auto t_prioritise = Clock::now();
    LodCut lod = selector_->select(camera, rq.reading, visibility, rq.budget);
    report.prioritise_ms = ms_since(t_prioritise);
    if (visibility != nullptr && rq.publish_visibility && std::string(source_->kind()) == "daemon") {
      // Prefetch hints for the daemon: the cut's visibility.
      std::vector<std::pair<NodeId, float>> published;
      published.reserve(lod.nodes.size());
      for (NodeId n : lod.nodes) published.emplace_back(n, nu_[selector_->index_of(n)]);
      RETURN_IF_ERROR(source_->publish_visibility(published));
    }
    cut = std::move(lod.nodes);
    report.blocks_per_level = lod.blocks_per_level;
    report.level = 0;
    for (int l = 0; l < layout.levels(); ++l) {
      if (report.blocks_per_level[l] > 0) report.level = l;
    }
  }

  const auto t_blocks = Clock::now();
  if (rq.single_texture) {
    if (!single_loaded_) {
      RETURN_IF_ERROR(load_single_volume(*renderer_, *source_, options_.wait));
      single_loaded_ = true;
    }
    report.acquire_ms = ms_since(t_blocks);
    ASSIGN_OR_RETURN(report.stats, renderer_->draw_single(camera));
  } else {
    ASSIGN_OR_RETURN(std::unique_ptr<Lease> lease, source_->acquire(cut));
    RETURN_IF_ERROR(lease->wait_all(options_.wait));
    report.acquire_ms = ms_since(t_blocks);
    ASSIGN_OR_RETURN(report.stats, renderer_->draw(camera, lease->ready()));
  }
  report.total_ms = ms_since(t_start);
  return report;
}

}  // namespace voltree::render
