#include "render/lod.h"

#include <algorithm>
#include <cmath>
#include <queue>
#include <string>

#include "render/visibility_order.h"
#include "storage/enum_names.h"

namespace voltree::render {

namespace {
constexpr EnumNames<LodMetric, 7> kMetricNames{{{LodMetric::kImage, "image"},
                                                {LodMetric::kMse, "mse"},
                                                {LodMetric::kSnrmse, "snrmse"},
                                                {LodMetric::kScreen, "screen"},
                                                {LodMetric::kImageHistogram, "image-hist"},
                                                {LodMetric::kMsePaper, "mse-paper"},
                                                {LodMetric::kSnrmsePaper, "snrmse-paper"}}};
constexpr EnumNames<LodEmission, 3> kEmissionNames{{{LodEmission::kMean, "mean"},
                                                    {LodEmission::kHistogram, "hist"},
                                                    {LodEmission::kNone, "none"}}};
constexpr EnumNames<LodThickness, 3> kThicknessNames{{{LodThickness::kOff, "off"},
                                                      {LodThickness::kOn, "on"},
                                                      {LodThickness::kOpacity, "opacity"}}};
}  // namespace

const char* lod_metric_name(LodMetric m) { return enum_name(kMetricNames, m); }
std::optional<LodMetric> parse_lod_metric(std::string_view s) { return parse_enum(kMetricNames, s); }
const char* lod_emission_name(LodEmission e) { return enum_name(kEmissionNames, e); }
std::optional<LodEmission> parse_lod_emission(std::string_view s) {
  return parse_enum(kEmissionNames, s);
}
const char* lod_thickness_name(LodThickness t) { return enum_name(kThicknessNames, t); }
std::optional<LodThickness> parse_lod_thickness(std::string_view s) {
  return parse_enum(kThicknessNames, s);
}

LodReading reading_preset(LodMetric m) {
  LodReading r;  // mse × none × thickness off × area on × visibility on
  switch (m) {
    case LodMetric::kImage:
    case LodMetric::kImageHistogram:
      r.error = ErrorMetric::kImage;
      r.emission = m == LodMetric::kImage ? LodEmission::kMean : LodEmission::kHistogram;
      r.thickness = LodThickness::kOn;
      break;
    case LodMetric::kMse:
    case LodMetric::kSnrmse:
    case LodMetric::kMsePaper:
    case LodMetric::kSnrmsePaper:
      r.error = m == LodMetric::kMse || m == LodMetric::kMsePaper ? ErrorMetric::kMse
                                                                  : ErrorMetric::kSnrmse;
      r.area = false;
      // §V: "we directly used the multiresolution error as the importance value".
      r.visibility = m == LodMetric::kMse || m == LodMetric::kSnrmse;
      break;
    case LodMetric::kScreen: break;
  }
  return r;
}

std::optional<LodMetric> preset_of(const LodReading& r) {
  for (const auto& [m, name] : kMetricNames) {
    if (reading_preset(m) == r) return m;
  }
  return std::nullopt;
}

std::string reading_label(const LodReading& r) {
  if (auto m = preset_of(r)) return lod_metric_name(*m);
  return std::string("error=") + error_metric_name(r.error) + " emission=" +
         lod_emission_name(r.emission) + " thickness=" + lod_thickness_name(r.thickness) +
         " area=" + (r.area ? "on" : "off") + " visibility=" + (r.visibility ? "on" : "off");
}

Result<LodSelector> LodSelector::Create(const ErrorModel& model, const Layout& layout,
                                        const Vec3& spacing) {
  if (model.node_count() != layout.node_count()) {
    return Status::InvalidArgument("LOD: the error model has " + std::to_string(model.node_count()) +
                                   " nodes, the layout " + std::to_string(layout.node_count()));
  }
  if (model.node_count() > 0 && !(model.node(0) == layout.root())) {
    return Status::InvalidArgument("LOD: the error model's first node is not the layout's root");
  }
  LodSelector s;
  s.model_ = &model;
  s.layout_ = layout;
  s.spacing_ = spacing;
  return s;
}

void LodSelector::set_transfer_function(const TransferFunction& tf) {
  set_transfer_function(TfTables::Build(tf));
}

void LodSelector::set_transfer_function(const TfTables& tables) {
  // Empty: every value any brick of the subtree could sample (apron included) is drawn
  // transparent, by the rule the renderer culls with (TfTables::transparent); decided per
  // node when the refinement reaches it (is_empty), so a TF edit costs no pass over the tree.
  tf_ = tables;
  have_tf_ = true;
}

void LodSelector::set_errors(const NodeErrors& errors) {
  error_ = errors.error;
  emission_ = errors.emission;
  histogram_emission_ = errors.histogram_emission;
  histogram_opacity_ = errors.histogram_opacity;
  histogram_opacity_.resize(node_count(), 0);
  error_.resize(node_count(), 0);
  emission_.resize(node_count(), 0);
  histogram_emission_.resize(node_count(), 0);
}

void LodSelector::physical_box(int64_t i, Vec3* lo, Vec3* hi) const {
  // As floats, as the per-node arrays held them before (the same boxes, the same cuts).
  const Box3 w = layout_.world_box(model_->node(i));
  float b[6];
  for (int a = 0; a < 3; ++a) {
    b[a] = static_cast<float>(static_cast<double>(w.lo[a]) * spacing_[a]);
    b[3 + a] = static_cast<float>(static_cast<double>(w.hi[a]) * spacing_[a]);
  }
  *lo = {b[0], b[1], b[2]};
  *hi = {b[3], b[4], b[5]};
}

namespace {

// t: the block's volume over the area of its box projected on the plane normal to the ray
// from the eye through its centre, in voxels of the finest axis.
double average_thickness(const Vec3& lo, const Vec3& hi, const Vec3& eye, double min_spacing) {
  const double sx = hi.x - lo.x, sy = hi.y - lo.y, sz = hi.z - lo.z;
  double dx = 0.5 * (lo.x + hi.x) - eye.x, dy = 0.5 * (lo.y + hi.y) - eye.y,
         dz = 0.5 * (lo.z + hi.z) - eye.z;
  const double len = std::sqrt(dx * dx + dy * dy + dz * dz);
  if (len > 0) {
    dx /= len;
    dy /= len;
    dz /= len;
  } else {
    dz = 1;
  }
  const double projected = sy * sz * std::abs(dx) + sx * sz * std::abs(dy) + sx * sy * std::abs(dz);
  return projected > 0 ? sx * sy * sz / projected / min_spacing : 0;
}

// A value of set_errors' arrays; 0 before any (as a selector with no errors yet).
double stored(const std::vector<double>& values, int64_t i) {
  return i < static_cast<int64_t>(values.size()) ? values[i] : 0.0;
}

// (1 - (1 - α)^t) / α: the opacity accumulated through thickness t per unit of α (→ t as
// α → 0, written with log1p/expm1 so that small α does not cancel).
double accumulated_opacity_factor(double alpha, double t) {
  if (alpha <= 1e-12) return t;
  if (alpha >= 1) return 1;
  return -std::expm1(t * std::log1p(-alpha)) / alpha;
}

}  // namespace

LodSelector::ViewTerms LodSelector::view_terms(const Camera& camera, const LodReading& reading,
                                               const NodeVisibility* visibility) const {
  return {&camera,
          &reading,
          visibility,
          1.0 / (static_cast<double>(camera.width()) * camera.height()),
          std::min({spacing_.x, spacing_.y, spacing_.z}),
          camera.eye()};
}

// The node's screen rectangle, empty when it is outside the frustum or behind the eye.
Camera::Rect LodSelector::screen_rect(int64_t i, const ViewTerms& v) const {
  Vec3 lo, hi;
  physical_box(i, &lo, &hi);
  return screen_rect(lo, hi, v);
}

Camera::Rect LodSelector::screen_rect(const Vec3& lo, const Vec3& hi, const ViewTerms& v) const {
  const auto& m = v.camera->view_projection();
  bool front = false;
  for (int k = 0; k < 8 && !front; ++k) {
    const Vec3 q{(k & 1) ? hi.x : lo.x, (k & 2) ? hi.y : lo.y, (k & 4) ? hi.z : lo.z};
    const double w = m.at(3, 0) * q.x + m.at(3, 1) * q.y + m.at(3, 2) * q.z + m.at(3, 3);
    front = w > 0;
  }
  return front ? v.camera->screen_rect(lo, hi) : Camera::Rect{};
}

LodSelector::Priority LodSelector::priority(int64_t i, const ViewTerms& v) const {
  const LodReading& reading = *v.reading;
  Vec3 lo, hi;
  physical_box(i, &lo, &hi);
  const Camera::Rect r = screen_rect(lo, hi, v);
  Priority p;
  if (r.empty()) return p;
  p.inside = true;
  const double a = static_cast<double>(r.x1 - r.x0) * (r.y1 - r.y0) * v.inv_pixels;
  const double nu = v.visibility && reading.visibility ? static_cast<double>(v.visibility->nu(i, lo, hi)) : 1.0;
  double thickness = 1;
  if (reading.thickness != LodThickness::kOff) {
    const double t = average_thickness(lo, hi, v.eye, v.min_spacing);
    const double opacity = lazy_ ? lazy_->histogram_opacity(i) : stored(histogram_opacity_, i);
    thickness = reading.thickness == LodThickness::kOn ? t : accumulated_opacity_factor(opacity, t);
  }
  const double size = thickness * (reading.area ? a : 1.0) * nu;
  const double error = lazy_ ? lazy_->error(i) : stored(error_, i);
  switch (reading.emission) {
    case LodEmission::kMean:
    case LodEmission::kHistogram: {
      p.tie = error * size;
      const double emission = reading.emission == LodEmission::kMean
                                  ? (lazy_ ? lazy_->emission(i) : stored(emission_, i))
                                  : (lazy_ ? lazy_->histogram_emission(i) : stored(histogram_emission_, i));
      p.importance = emission * p.tie;
      break;
    }
    case LodEmission::kNone:
      p.importance = error * size;
      p.tie = thickness * a * nu;
      break;
  }
  return p;
}

void LodSelector::prioritise(const Camera& camera, const LodReading& reading, const float* visibility,
                             std::vector<double>* importance, std::vector<double>* tie,
                             std::vector<uint8_t>* inside) const {
  const int64_t n = node_count();
  importance->resize(n);
  if (tie) tie->resize(n);
  if (inside) inside->resize(n);
  const std::optional<ArrayVisibility> array =
      visibility ? std::optional<ArrayVisibility>(visibility) : std::nullopt;
  const ViewTerms v = view_terms(camera, reading, array ? &*array : nullptr);
  for (int64_t i = 0; i < n; ++i) {
    const Priority p = priority(i, v);
    (*importance)[i] = p.importance;
    if (tie) (*tie)[i] = p.tie;
    if (inside) (*inside)[i] = p.inside ? 1 : 0;
  }
}

LodCut LodSelector::select(const Camera& camera, const LodReading& reading, const float* visibility,
                           int64_t budget) {
  if (visibility == nullptr) return select_with(camera, reading, nullptr, budget);
  const ArrayVisibility array(visibility);
  return select_with(camera, reading, &array, budget);
}

LodCut LodSelector::select(const Camera& camera, const LodReading& reading, const NodeVisibility& visibility,
                           int64_t budget) {
  return select_with(camera, reading, &visibility, budget);
}

LodCut LodSelector::select_with(const Camera& camera, const LodReading& reading,
                                const NodeVisibility* visibility, int64_t budget) {
  const ViewTerms v = view_terms(camera, reading, visibility);
  return refine_in_order(
      camera, budget, [&](int32_t i) { return !screen_rect(i, v).empty(); },
      [&](int32_t i) { return priority(i, v); });
}

LodCut LodSelector::select_by(const Camera& camera, const std::vector<double>& importance,
                              const std::vector<double>& tie, int64_t budget) {
  const LodReading screen = reading_preset(LodMetric::kScreen);
  const ViewTerms v = view_terms(camera, screen, nullptr);
  return refine_in_order(
      camera, budget, [&](int32_t i) { return !screen_rect(i, v).empty(); },
      [&](int32_t i) {  // the caller's keys
        Priority p;
        p.inside = true;
        p.importance = i < static_cast<int64_t>(importance.size()) ? importance[i] : 0;
        p.tie = i < static_cast<int64_t>(tie.size()) ? tie[i] : 0;
        return p;
      });
}

template <typename InsideOf, typename PriorityOf>
LodCut LodSelector::refine_in_order(const Camera& camera, int64_t budget, InsideOf&& inside_of,
                                    PriorityOf&& priority_of) {
  LodCut out;
  out.blocks_per_level.assign(layout_.levels(), 0);
  nodes_evaluated_ = 0;
  const int64_t limit = budget <= 0 ? INT64_MAX : budget;
  // Whether a node is in the view and empty, decided when the refinement first reaches it
  // (as the root, or as a child of a node being refined); its keys (and so its error) only
  // when it is added to the cut.
  struct Reached {
    bool inside, empty;
  };
  auto reach = [&](int32_t i) {
    ++nodes_evaluated_;
    return Reached{inside_of(i), is_empty(i)};
  };
  auto costly = [&](const Reached& r) {
    if (!r.inside) {
      ++out.skipped_outside;
      return false;
    }
    if (r.empty) {
      ++out.skipped_empty;
      return false;
    }
    return true;
  };

  struct Entry {
    double key, tie;
    int32_t index;
    bool operator<(const Entry& o) const {
      if (key != o.key) return key < o.key;
      if (tie != o.tie) return tie < o.tie;
      return index > o.index;  // deterministic: lower index first
    }
  };
  std::priority_queue<Entry> queue;
  std::vector<int32_t> cut;  // kept (not refined) nodes
  int64_t count = 0;
  auto add = [&](int32_t i) {
    ++count;
    if (has_children(i)) {
      const Priority p = priority_of(i);
      queue.push({p.importance, p.tie, i});
    } else {
      cut.push_back(i);
    }
  };
  if (node_count() > 0 && limit >= 1) {
    const Reached root = reach(0);
    if (costly(root)) add(0);
  }
  // One refinement order per view and TF (the queue's); the cut for a budget is its
  // longest prefix that fits: the first refinement that would exceed the budget ends the
  // selection (skipping it and going on would make cuts for growing budgets not nested).
  Reached kids[8];
  int32_t child[8];
  while (!queue.empty()) {
    const Entry e = queue.top();
    const int k = children(e.index, child);
    int costly_children = 0;
    for (int c = 0; c < k; ++c) {
      kids[c] = reach(child[c]);
      if (kids[c].inside && !kids[c].empty) ++costly_children;
    }
    if (count - 1 + costly_children > limit) break;
    queue.pop();
    ++out.refinements;
    --count;
    for (int c = 0; c < k; ++c) {
      if (costly(kids[c])) add(child[c]);
    }
  }
  while (!queue.empty()) {
    cut.push_back(queue.top().index);
    queue.pop();
  }

  std::vector<NodeId> nodes;
  nodes.reserve(cut.size());
  for (int32_t i : cut) nodes.push_back(model_->node(i));
  const Vec3 eye_leaf{camera.eye().x / spacing_.x, camera.eye().y / spacing_.y,
                      camera.eye().z / spacing_.z};
  const std::vector<size_t> order = front_to_back(layout_, nodes, eye_leaf);
  out.nodes.reserve(nodes.size());
  for (size_t k : order) {
    out.nodes.push_back(nodes[k]);
    ++out.blocks_per_level[nodes[k].level()];
  }
  return out;
}

}  // namespace voltree::render
