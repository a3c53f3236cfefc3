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
// (blocks behind it keep the ν they had, or take the last table's), and VisibilityCache
// skips the estimate while the view turned less than θ.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include "render/camera.h"
#include "render/gl_context.h"
#include "render/gl_objects.h"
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
Result<OpacityVolume> make_opacity_volume(const Layout& layout, const Vec3& spacing, int level,
                                          const std::vector<BlockView>& views,
                                          const TfTables& tables);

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

// Summed-area table (inclusive) of w×h values, x fastest, modulo 2^32.
void summed_area_table(const uint32_t* in, int w, int h, uint32_t* out);
// Sum over [x0, x1) × [y0, y1) from an inclusive table (exact modulo 2^32).
uint32_t sat_rect_sum(const uint32_t* sat, int w, int x0, int y0, int x1, int y1);

struct VisibilityTimings {
  double seconds = 0;         // the whole estimate
  double slab_seconds = 0;    // compositing slices (GPU backend: measured with glFinish)
  double sat_seconds = 0;
  double blocks_seconds = 0;
};

// ν per box (`out` resized to boxes.size(); with front_fraction < 1 and `out` already of
// that size, blocks beyond the front part keep their value).
class CpuVisibility {
 public:
  void estimate(const Camera& camera, const OpacityVolume& volume,
                const std::vector<VisibilityBox>& boxes, const VisibilityOptions& options,
                std::vector<float>* out, VisibilityTimings* timings = nullptr);
  // The accumulated opacity after the last estimate (the plan's width × height, top row
  // first).
  const std::vector<float>& accumulated() const { return alpha_; }

 private:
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
  // Reads the accumulated opacity (tests).
  Result<std::vector<float>> read_accumulated() const;
  // Builds the table of `values` (w × h) on the GPU and reads it back (tests, benchmarks).
  Result<std::vector<uint32_t>> sat_of(const std::vector<uint32_t>& values, int w, int h,
                                       SatMethod method);

 private:
  GpuVisibility() = default;
  Status ensure_size(int w, int h);
  Status build_sat(int w, int h, SatMethod method, bool from_alpha, uint32_t scale, GLuint* result);

  Program slab_, blocks_, quantise_, doubling_, rows_, columns_;
  Texture volume_, alpha_;
  Dims3 volume_dims_;
  Buffer sat_a_, sat_b_, rects_, nu_;
  size_t rects_bytes_ = 0, nu_bytes_ = 0;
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
