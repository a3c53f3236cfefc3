// LOD selection (docs/PAPER.md §3, §7): the importance of every node of the tree for a view,
// and the greedy refinement of a cut from the root until a budget of blocks is met.
//
//   LodSelector::Create(model, layout, spacing)   once per store (nothing per node: a node's
//                                                box comes from its id and the layout, its
//                                                children from the model's ids)
//   set_transfer_function(tf)                    per TF edit: which nodes are empty under it
//   set_errors(errors)                           per TF edit: e and |CIELUV(c(m)α(m))|
//   select(camera, reading, visibility, budget)  per frame: the cut, front to back (ν of
//                                                the nodes it reaches, asked of a
//                                                NodeVisibility: render/node_visibility.h)
//
// Importance: the readings of Eqn 5 as orthogonal choices (issue 14), a `LodReading`:
//   I = E · e · T · A · N
//   e  --error      image (Eqn 6 as written), image-cd, image-de (storage/errors.h), mse,
//                   snrmse: the normalised multiresolution error of that reading
//   E  --emission   mean: |CIELUV(c(m)α(m))| at the block's mean m (Eqn 5); hist: averaged
//                   over the block's histogram; none: 1
//   T  --thickness  on: t; off: 1; opacity: (1 - (1 - ᾱ)^t) / ᾱ, so that E·T is the colour
//                   times the opacity accumulated through the block rather than α·t (ᾱ: the
//                   histogram's mean opacity; → t as ᾱ → 0)
//   A  --area       on: a; off: 1
//   N  --visibility on: ν (when the caller passes one); off: 1
// The --metric names are presets of these (reading_preset):
//   image         image  × mean × area on  × thickness on  × visibility on   (Eqn 5)
//   image-hist    image  × hist × area on  × thickness on  × visibility on
//   mse, snrmse   mse/snrmse × none × area off × thickness off × visibility on (e·ν)
//   mse-paper, snrmse-paper   the same with visibility off: e alone, as §V ran them
//   screen        mse × none × area on × thickness off × visibility on (Guthe et al. 2002:
//                 the block's error bound, Eqn 1's max over the subtree, times its
//                 projected size)
// t: the average thickness of the block along the view, volume / area of the box projected
// on the plane normal to the ray through its centre (in voxels of the finest axis); a: the
// block's screen rectangle as a fraction of the image. Ties (e.g. nodes whose mean is
// transparent, so that the emission factor is 0) are broken by the same product without
// the emission (e·T·A·N); without an emission factor, by T·A·N with A = a even when the
// area is off, so such nodes are still refined in a sensible order.
//
// Cost: a node costs one block of the budget, except nodes outside the view frustum or
// empty under the transfer function (TfTables::transparent over the node's subtree range,
// ErrorModel::subtree_min/max: every value a brick of the node or of any descendant could
// sample, apron included): they are left out of the cut and never refined. Replacing a
// node by its children costs (costly children − 1). The refinements come in one order per
// view, TF and metric (descending importance); the cut for a budget B is the longest
// prefix of that order that fits in B, so cuts for growing budgets are nested, and the cut
// never exceeds B. Budget 0: no limit (every non-empty visible leaf).
//
// Thread-safety: one thread per selector (select() reuses scratch arrays).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "render/camera.h"
#include "render/node_visibility.h"
#include "storage/errors.h"
#include "storage/layout.h"
#include "storage/lazy_errors.h"
#include "storage/node_id.h"
#include "storage/status.h"
#include "storage/tf_tables.h"
#include "storage/transfer_function.h"
#include "storage/types.h"

namespace voltree::render {

// The presets of `--metric` (LodReading below).
enum class LodMetric { kImage, kMse, kSnrmse, kScreen, kImageHistogram, kMsePaper, kSnrmsePaper };
// "image", "mse", "snrmse", "screen", "image-hist", "mse-paper", "snrmse-paper"
const char* lod_metric_name(LodMetric m);
std::optional<LodMetric> parse_lod_metric(std::string_view s);

enum class LodEmission { kMean, kHistogram, kNone };
enum class LodThickness { kOff, kOn, kOpacity };
const char* lod_emission_name(LodEmission e);    // "mean", "hist", "none"
std::optional<LodEmission> parse_lod_emission(std::string_view s);
const char* lod_thickness_name(LodThickness t);  // "off", "on", "opacity"
std::optional<LodThickness> parse_lod_thickness(std::string_view s);

// One reading of the importance (the table at the top of this file).
struct LodReading {
  ErrorMetric error = ErrorMetric::kMse;
  LodEmission emission = LodEmission::kNone;
  LodThickness thickness = LodThickness::kOff;
  bool area = true;
  bool visibility = true;
  bool operator==(const LodReading& o) const {
    return error == o.error && emission == o.emission && thickness == o.thickness &&
           area == o.area && visibility == o.visibility;
  }
  bool operator!=(const LodReading& o) const { return !(*this == o); }
};
LodReading reading_preset(LodMetric m);
// The preset this reading is, if it is one.
std::optional<LodMetric> preset_of(const LodReading& r);
// "image" for a preset, else "error=image-de emission=none thickness=off area=on
// visibility=on" (the full reading, as the JSON and compare's rows name it).
std::string reading_label(const LodReading& r);
// The errors (ErrorModel::compute) a reading needs.
inline ErrorMetric error_metric_for(const LodReading& r) { return r.error; }
inline ErrorMetric error_metric_for(LodMetric m) { return reading_preset(m).error; }

struct LodCut {
  std::vector<NodeId> nodes;           // front to back
  std::vector<int> blocks_per_level;   // indexed by level, layout.levels() entries
  int64_t refinements = 0;             // nodes replaced by their children
  int64_t skipped_empty = 0;           // nodes left out: empty under the TF
  int64_t skipped_outside = 0;         // nodes left out: outside the view frustum
};

class LodSelector {
 public:
  // REQUIRES: `model` was loaded from a store with `layout`; it must outlive the selector.
  // Errors: InvalidArgument when the model's nodes do not match the layout.
  static Result<LodSelector> Create(const ErrorModel& model, const Layout& layout,
                                    const Vec3& spacing);

  // Which nodes are empty under the TF (transparent over the node's subtree range).
  void set_transfer_function(const TfTables& tables);
  // The same through TfTables::Build(tf).
  void set_transfer_function(const TransferFunction& tf);
  // The per-node errors of the metric to be used (ErrorModel::compute(tf, error_metric_for(m))).
  // REQUIRES: errors.error.size() == node_count().
  void set_errors(const NodeErrors& errors);
  // Or: errors computed on demand (issue 21), for the nodes the refinement looks at; the
  // caller keeps `lazy` on this TF (LazyErrors::set_transfer_function) and on the metric of
  // the reading passed to select() (set_metric). The cuts equal those of set_errors with
  // ErrorModel::compute's arrays, node for node. Null: back to the arrays of set_errors.
  void set_lazy_errors(LazyErrors* lazy) { lazy_ = lazy; }

  // Importance of every node for `camera` (dense index); `visibility` (dense index, may be
  // null: ν = 1) multiplies it when the reading's visibility is on. Nodes outside the
  // frustum get 0; `inside` (may be null) receives 1 for nodes in the frustum. Pure
  // function of its inputs.
  void prioritise(const Camera& camera, const LodReading& reading, const float* visibility,
                  std::vector<double>* importance, std::vector<double>* tie = nullptr,
                  std::vector<uint8_t>* inside = nullptr) const;
  void prioritise(const Camera& camera, LodMetric metric, const float* visibility,
                  std::vector<double>* importance, std::vector<double>* tie = nullptr,
                  std::vector<uint8_t>* inside = nullptr) const {
    prioritise(camera, reading_preset(metric), visibility, importance, tie, inside);
  }

  // The cut for `budget` blocks (0: no limit), sorted front to back. Evaluates only the
  // nodes the refinement reaches: the cut and its frontier (the children of refined nodes);
  // ν is asked of `visibility` for those nodes only (a VisibilityField: no array over every
  // node, issue 21).
  LodCut select(const Camera& camera, const LodReading& reading, const NodeVisibility& visibility,
                int64_t budget);
  // The same with ν from an array over every node (dense index; null: ν = 1).
  LodCut select(const Camera& camera, const LodReading& reading, const float* visibility,
                int64_t budget);
  LodCut select(const Camera& camera, LodMetric metric, const float* visibility, int64_t budget) {
    return select(camera, reading_preset(metric), visibility, budget);
  }

  // The cut for `budget` by an importance (and tie-break key) the caller measured, dense
  // index (the oracle of `voltree compare`); the frustum and emptiness as in select().
  LodCut select_by(const Camera& camera, const std::vector<double>& importance,
                   const std::vector<double>& tie, int64_t budget);

  // The children of node i (dense indices, ascending), for tools that walk the tree
  // themselves; returns how many (ErrorModel::children).
  int children(int64_t i, int32_t out[8]) const { return model_->children(i, out); }
  bool has_children(int64_t i) const { return !model_->is_leaf(i); }

  int64_t node_count() const { return model_->node_count(); }
  NodeId node(int64_t i) const { return model_->node(i); }
  int64_t index_of(NodeId n) const { return model_->index_of(n); }
  bool is_empty(int64_t i) const {
    return have_tf_ && tf_.transparent(model_->subtree_min(i), model_->subtree_max(i));
  }
  // Nodes whose importance the last select() computed.
  int64_t nodes_evaluated() const { return nodes_evaluated_; }
  // The node's world box in physical units (leaf voxels × spacing).
  void physical_box(int64_t i, Vec3* lo, Vec3* hi) const;
  const Layout& layout() const { return layout_; }
  const Vec3& spacing() const { return spacing_; }

 private:
  LodSelector() = default;
  // What the refinement needs of a node: whether it is in the frustum, its importance and
  // the tie-break key.
  struct Priority {
    bool inside = false;
    double importance = 0, tie = 0;
  };
  // The per-view terms shared by every node's priority.
  struct ViewTerms {
    const Camera* camera;
    const LodReading* reading;
    const NodeVisibility* visibility;  // null: ν = 1
    double inv_pixels, min_spacing;
    Vec3 eye;
  };
  ViewTerms view_terms(const Camera& camera, const LodReading& reading, const NodeVisibility* visibility) const;
  LodCut select_with(const Camera& camera, const LodReading& reading, const NodeVisibility* visibility,
                     int64_t budget);
  // The node's screen rectangle; empty outside the frustum or behind the eye.
  Camera::Rect screen_rect(int64_t i, const ViewTerms& v) const;
  Camera::Rect screen_rect(const Vec3& lo, const Vec3& hi, const ViewTerms& v) const;
  // Node i's priority (prioritise() for one node); the errors from the arrays or `lazy_`.
  Priority priority(int64_t i, const ViewTerms& v) const;
  // The greedy refinement, asking `inside_of(i)` of each node it reaches and
  // `priority_of(i)` of each inner node it adds to the cut.
  template <typename InsideOf, typename PriorityOf>
  LodCut refine_in_order(const Camera& camera, int64_t budget, InsideOf&& inside_of, PriorityOf&& priority_of);

  const ErrorModel* model_ = nullptr;
  Layout layout_;
  Vec3 spacing_{1, 1, 1};
  TfTables tf_;  // emptiness is decided per node when asked (is_empty)
  bool have_tf_ = false;
  std::vector<double> error_, emission_, histogram_emission_, histogram_opacity_;
  LazyErrors* lazy_ = nullptr;
  int64_t nodes_evaluated_ = 0;
};

}  // namespace voltree::render
