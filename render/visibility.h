// Visibility estimation (docs/PAPER.md §6, Appendix): ν = 1 − ᾱ per block, ᾱ the mean
// accumulated opacity over the block's screen rectangle just before the first slice that
// reaches the block.
//
// A low-resolution level of the tree (OpacityVolume: optical depth per unit length under
// the transfer function) is composited front to back as view-aligned slices, one slice
// per `slice_spacing` level voxels of depth, starting at the volume's nearest depth. The
// slices go in groups of `slices_per_group`; before each group the summed-area table of
// the accumulated opacity is built and every block whose nearest vertex lies in that
// group's depth range takes ν = 1 − (rectangle sum) / (rectangle area). Blocks nearer than
// the first slice get ν = 1.
//
// Two backends compute the same thing: CpuVisibility (tests, comparison) and GpuVisibility
// (compute shaders: shaders/visibility_slab.comp.glsl composites a group of slices,
// shaders/sat_*.comp.glsl build the table, shaders/visibility_blocks.comp.glsl averages).
// The accumulated opacity is quantised to integers for the table (`sat_scale` per unit,
// chosen so that any rectangle sum fits 32 bits): the table is exact, identical on both
// backends, and a rectangle sum is exact even where the full table wraps modulo 2^32.
//
// The paper's savings: `front_fraction` < 1 composites only the front part of the slices
// (blocks behind it keep the ν they had, or take the last table's; a VisibilityField: the
// previous estimate's), and VisibilityCache skips the estimate while the view turned less
// than θ.
//
// Two ways to ask (issue 21): per box (`estimate(…, boxes, …, out)`: a ν for every box
// given, tests and benchmarks), or on demand (`estimate(…, VisibilityField*)`): the
// estimate keeps the table before each group, and VisibilityField::nu places one box and
// reads one rectangle sum when the LOD selection reaches its node — exactly the per-box
// value, with memory independent of the number of boxes.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <vector>

#include "render/camera.h"
#include "render/gl_context.h"
#include "render/gl_objects.h"
#include "render/node_visibility.h"
#include "storage/block_source.h"
#include "storage/layout.h"
#include "storage/status.h"
#include "storage/tf_tables.h"
#include "storage/transfer_function.h"
#include "storage/types.h"

namespace voltree::render {

struct OpacityVolume {
  int level = 0;
  Dims3 dims;                 // level voxels (Layout::level_dims)
  Vec3 voxel_size{1, 1, 1};   // physical size of one level voxel (spacing × scale)
  Vec3 extent{1, 1, 1};       // physical extent of the volume (dims × spacing)
  std::vector<float> kappa;   // optical depth per physical unit, x fastest
};

// The deepest level with at most `max_voxels` voxels (at least the root).
int default_visibility_level(const Layout& layout, int64_t max_voxels = int64_t{1} << 15);

// Assembles the level from the views of all its nodes (any order) and maps every value
// through the TF's opacity, given per min(spacing) of distance as the renderer takes it:
// κ = −ln(1 − α) / min(spacing). Errors: InvalidArgument when views are missing or of
// another level.
Result<OpacityVolume> make_opacity_volume(const Layout& layout, const Vec3& spacing, int level,
                                          const std::vector<BlockView>& views,
                                          const TransferFunction& tf);
// The same from the shared sampled transfer function (storage/tf_tables.h).
// missing_transparent: a node of the level with no view (a damaged block, Lease::failed) is
// taken as fully transparent rather than an error.
Result<OpacityVolume> make_opacity_volume(const Layout& layout, const Vec3& spacing, int level,
                                          const std::vector<BlockView>& views,
                                          const TfTables& tables, bool missing_transparent = false);

enum class SatMethod {
  kDoubling,  // the paper's 2·log2(n) passes: T_i(x) = T_{i-1}(x) + T_{i-1}(x − 2^{i−1})
  kRowScan,   // one pass over the rows, one over the columns, each invocation scanning a line
};
const char* sat_method_name(SatMethod m);

struct VisibilityOptions {
  // The estimate's image: the view's pixels in f×f tiles, one ray per tile through its
  // centre, f = ceil(longer side / max_resolution) (f = 1 when max_resolution <= 0 or the
  // view is no larger). ν is an area average of the opacity of a level of a few tens of
  // voxels per axis, so more rays than a few per level voxel buy nothing; the default
  // keeps 4+ rays per level voxel (docs/bench/lod.md measures what it changes in ν).
  int max_resolution = 128;
  int slices_per_group = 8;
  double slice_spacing = 1.0;    // level voxels (of the smallest axis) between slices
  double front_fraction = 1.0;   // (0, 1]: the part of the slices composited
  SatMethod sat = SatMethod::kRowScan;
};

// One box per block, physical units.
struct VisibilityBox {
  Vec3 lo, hi;
};

// What both backends share: the slices and which blocks are read after which group.
struct VisibilityPlan {
  int width = 0, height = 0;  // the estimate's image (view pixels / factor, rounded up)
  int factor = 1;             // view pixels per estimate pixel, each axis
  double z0 = 0, dz = 1;     // depth of the first slice's front, and the slice spacing
  int slices = 0;            // composited (the front part)
  int total_slices = 0;      // the whole depth (slices < total_slices: a front part)
  int groups = 0;            // ceil(slices / slices_per_group)
  int slices_per_group = 1;
  uint32_t sat_scale = 1;    // integer units per unit of opacity
  // Blocks sorted by the group before which they are read (0 .. groups; `groups`: after
  // the last group); group_begin has groups + 2 entries.
  std::vector<int32_t> order;
  std::vector<int32_t> group_begin;
  std::vector<Camera::Rect> rect;  // per block (input index), in the plan's pixels (rounded out)
  std::vector<uint8_t> behind;     // per block: beyond the composited front part
};
VisibilityPlan make_visibility_plan(const Camera& camera, const OpacityVolume& volume,
                                    const std::vector<VisibilityBox>& boxes,
                                    const VisibilityOptions& options);
// The plan's image, slices and groups alone (no box: order, group_begin, rect, behind empty).
VisibilityPlan make_visibility_plan(const Camera& camera, const OpacityVolume& volume,
                                    const VisibilityOptions& options);

// Where one box is read in a plan: what make_visibility_plan computes for each box.
struct VisibilityPlacement {
  Camera::Rect rect;    // in the plan's pixels (rounded out); empty: ν = 1
  int group = 0;        // read before this group (0: ν = 1; `groups`: after the last group)
  bool behind = false;  // beyond the composited front part
};
VisibilityPlacement place_box(const VisibilityPlan& plan, const Camera& camera, const Vec3& lo,
                              const Vec3& hi);
// ν = 1 − sum / (area · scale) of a non-empty rectangle, in float as
// shaders/visibility_blocks.comp.glsl computes it (the same bits on both backends).
float nu_of_rect_sum(uint32_t sum, const Camera::Rect& r, uint32_t sat_scale);

// Summed-area table (inclusive) of w×h values, x fastest, modulo 2^32.
void summed_area_table(const uint32_t* in, int w, int h, uint32_t* out);
// Sum over [x0, x1) × [y0, y1) from an inclusive table (exact modulo 2^32).
uint32_t sat_rect_sum(const uint32_t* sat, int w, int x0, int y0, int x1, int y1);

struct VisibilityTimings {
  double seconds = 0;         // the whole estimate
  double slab_seconds = 0;    // compositing slices (GPU backend: measured with glFinish)
  double sat_seconds = 0;
  double blocks_seconds = 0;  // per box: ν of every box; a field: keeping the tables
  double readback_seconds = 0;  // a field on the GPU: the tables read back (once)
};

// An estimate kept for ν on demand (issue 21): the camera, the plan's frame (image, slices,
// groups; no box) and the summed-area table before each group 1 .. groups (width × height
// uint32 each, ≤ 128² by default). nu(lo, hi) places the box as the plan does (its
// nearest vertex's depth → group, its screen rectangle in the plan's pixels) and reads one
// rectangle sum: O(1), the bits the per-box estimate gives that box on the same backend.
// Memory: the tables, independent of the number of boxes.
//
// front_fraction < 1 (the viewer while it moves): a box beyond the composited front part
// takes the ν the previous estimate gives it, when the field held one (an estimate with
// front_fraction < 1 keeps it; its own previous is dropped, so at most two estimates are
// held): evaluated with that estimate's camera and tables, and a box beyond that one's
// front part too takes its last table's. With no previous estimate, the last table's
// (what the per-box estimate gives a block with no earlier ν). The per-box estimate keeps
// each block's ν from whatever estimate last reached it; the field keeps one estimate back.
class VisibilityField final : public NodeVisibility {
 public:
  bool valid() const { return valid_; }
  // Forgets the estimate and the previous one.
  void clear();
  // ν of the box [lo, hi] (physical units). REQUIRES: valid().
  float nu(const Vec3& lo, const Vec3& hi) const;
  float nu(int64_t, const Vec3& lo, const Vec3& hi) const override { return nu(lo, hi); }
  const VisibilityPlan& plan() const { return plan_; }
  const Camera& camera() const { return camera_; }
  bool has_previous() const { return previous_ != nullptr; }
  // The table read before group g, 1 <= g <= groups (plan().width × height, x fastest).
  const uint32_t* table(int g) const {
    return tables_.data() + static_cast<size_t>(g - 1) * plan_.width * plan_.height;
  }
  // The tables held (this estimate's and the previous one's), in bytes.
  int64_t memory_bytes() const;

 private:
  friend class CpuVisibility;
  friend class GpuVisibility;
  // A new estimate for `camera` and `plan` (tables sized, to be filled): the current one
  // becomes the previous when `keep_previous` and it is valid.
  void begin(const Camera& camera, const VisibilityPlan& plan, bool keep_previous);
  // This estimate's ν; *behind: the box is beyond its front part.
  float own_nu(const Vec3& lo, const Vec3& hi, bool* behind) const;

  bool valid_ = false;
  Camera camera_;
  VisibilityPlan plan_;
  std::vector<uint32_t> tables_;
  std::unique_ptr<VisibilityField> previous_;
};

// ν per box (`out` resized to boxes.size(); with front_fraction < 1 and `out` already of
// that size, blocks beyond the front part keep their value).
class CpuVisibility {
 public:
  void estimate(const Camera& camera, const OpacityVolume& volume,
                const std::vector<VisibilityBox>& boxes, const VisibilityOptions& options,
                std::vector<float>* out, VisibilityTimings* timings = nullptr);
  // The same kept as tables, for ν on demand (with front_fraction < 1, a valid `field`
  // becomes its previous estimate: VisibilityField).
  void estimate(const Camera& camera, const OpacityVolume& volume, const VisibilityOptions& options,
                VisibilityField* field, VisibilityTimings* timings = nullptr);
  // The accumulated opacity after the last estimate (the plan's width × height, top row
  // first).
  const std::vector<float>& accumulated() const { return alpha_; }

 private:
  // Composites the plan's slices group by group; before group g (1 .. groups) for which
  // wants(g), builds the table and calls use(g, table).
  void composite(const Camera& camera, const OpacityVolume& volume, const VisibilityPlan& p,
                 const std::function<bool(int)>& wants,
                 const std::function<void(int, const uint32_t*)>& use, VisibilityTimings* t);
  std::vector<float> alpha_;
  std::vector<uint32_t> quantised_, sat_;
};

// REQUIRES: a current GlContext for every call and the destructor; one thread.
class GpuVisibility {
 public:
  static Result<std::unique_ptr<GpuVisibility>> Create(GlContext& context);
  ~GpuVisibility();
  // Uploads the level as a 3D R32F texture.
  Status set_volume(const OpacityVolume& volume);
  Status estimate(const Camera& camera, const OpacityVolume& volume,
                  const std::vector<VisibilityBox>& boxes, const VisibilityOptions& options,
                  std::vector<float>* out, VisibilityTimings* timings = nullptr);
  // The same kept as tables for ν on demand: every group's table copied on the GPU into
  // one buffer, read back once at the end (with front_fraction < 1, a valid `field`
  // becomes its previous estimate: VisibilityField).
  Status estimate(const Camera& camera, const OpacityVolume& volume, const VisibilityOptions& options,
                  VisibilityField* field, VisibilityTimings* timings = nullptr);
  // Reads the accumulated opacity (tests).
  Result<std::vector<float>> read_accumulated() const;
  // Builds the table of `values` (w × h) on the GPU and reads it back (tests, benchmarks).
  Result<std::vector<uint32_t>> sat_of(const std::vector<uint32_t>& values, int w, int h,
                                       SatMethod method);

 private:
  GpuVisibility() = default;
  Status ensure_size(int w, int h);
  Status build_sat(int w, int h, SatMethod method, bool from_alpha, uint32_t scale, GLuint* result);
  // Composites the plan's slices group by group; before group g (1 .. groups) for which
  // wants(g), builds the table and calls use(g, the buffer holding it).
  Status composite(const Camera& camera, const OpacityVolume& volume, const VisibilityPlan& p,
                   const VisibilityOptions& options, const std::function<bool(int)>& wants,
                   const std::function<Status(int, GLuint)>& use, VisibilityTimings* t);

  Program slab_, blocks_, quantise_, doubling_, rows_, columns_;
  Texture volume_, alpha_;
  Dims3 volume_dims_;
  Buffer sat_a_, sat_b_, rects_, nu_, tables_;
  size_t rects_bytes_ = 0, nu_bytes_ = 0, tables_bytes_ = 0;
  int width_ = 0, height_ = 0;
};

// The paper's reuse: a new estimate only when the view direction turned by at least θ
// since the last one (θ scaled by the distance to the target over the distance at zoom 1,
// so zooming in re-estimates sooner), or the image size or the TF changed.
class VisibilityCache {
 public:
  explicit VisibilityCache(double theta_deg = 5.0) : theta_deg_(theta_deg) {}
  // Whether `camera` needs a new estimate; `fit_distance`: the eye's distance at zoom 1.
  bool needs_update(const Camera& camera, double fit_distance) const;
  void updated(const Camera& camera) {
    valid_ = true;
    forward_ = camera.forward();
    width_ = camera.width();
    height_ = camera.height();
  }
  void invalidate() { valid_ = false; }

 private:
  double theta_deg_;
  bool valid_ = false;
  Vec3 forward_;
  int width_ = 0, height_ = 0;
};

}  // namespace voltree::render
