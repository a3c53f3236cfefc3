// Renderer: GPU ray casting of an LOD cut (docs/PAPER.md §7), headless, into an offscreen
// target that is read back as an image.
//
// A frame: sort the cut front to back (visibility_order.h), make its blocks resident in the
// brick pool (only new ones are uploaded), then draw each block's world box as proxy
// geometry; its fragments cast the ray through that box only, sampling the block's slot of
// the atlas, and are blended front to back into an RGBA32F accumulation target
// (premultiplied: dst += (1 - dst.a) * src). Blocks go in draw calls of `batch` blocks;
// between calls a texture barrier lets the next blocks read the accumulated opacity and
// skip pixels that are already opaque (early ray termination across blocks; within a
// block every ray stops at `ert_threshold`). See shaders/raycast.frag.glsl for the
// sampling, the opacity correction and why the result is seamless.
//
// The single-texture mode draws the whole volume at full resolution from one 3D texture
// through the same shader: the reference that block-by-block drawing is tested against.
//
// The cut is chosen by the caller (any set of non-overlapping nodes: a level, or an LOD
// cut), so visibility estimation and LOD selection (render/ too) can drive it, and may
// share the context, camera and framebuffer helpers.
//
// REQUIRES: the GlContext it was made with is current; one thread.
#pragma once

#include <epoxy/gl.h>

#include <array>
#include <cstdint>
#include <memory>
#include <vector>

#include "render/brick_pool.h"
#include "render/camera.h"
#include "render/gl_context.h"
#include "render/gl_objects.h"
#include "render/image.h"
#include "storage/block_source.h"
#include "storage/orientation.h"
#include "storage/layout.h"
#include "storage/status.h"
#include "storage/tf_tables.h"
#include "storage/transfer_function.h"
#include "storage/types.h"

namespace voltree::render {

// What the renderer needs to know of a store (StoreMeta gives it).
struct VolumeGeometry {
  Layout layout;
  Vec3 spacing{1, 1, 1};
  DataType dtype = DataType::kU8;
  // The store's value range (StoreMeta::value_min/max, stored units): the texels of the
  // types converted at upload are mapped through it (brick_pool.h texel_map).
  double value_min = 0, value_max = 0;
  // Where the volume sits in world space (a NIfTI orientation: StoreMeta::orientation), as
  // the physical frame [0, extent] -> world mm; none: the physical frame is the world.
  // camera() orbits in it (camera.h OrbitInWorld).
  bool placed = false;
  Mat4 local_to_world = Mat4::Identity();
  Camera camera(const View& view, int width, int height) const;
  // Physical extent of the volume: dims * spacing.
  Vec3 extent() const;
};

// The physical frame of a volume of `dims` and `spacing` (voxel i's centre at (i + 0.5) *
// spacing) -> world mm under a NIfTI orientation's voxel_to_world, kept rigid: the matrix's
// columns normalised (its scale is the spacing; a shear is not kept), the volume's centre
// mapped where the matrix maps it.
Mat4 local_to_world_of(const Orientation& o, const Dims3& dims, const Vec3& spacing);

struct RenderOptions {
  // Samples per leaf voxel along the ray (of the finest spacing); level-l blocks take
  // 2^(L-1-l) times longer steps. REQUIRES >= 1 (the apron covers half a step, no more).
  double sampling_rate = 1.0;
  // Gradient (central differences) shading with a headlight.
  bool shading = false;
  // A ray stops once its accumulated opacity reaches this.
  float ert_threshold = 0.99f;
  // Blocks per draw call; 0: the whole cut in one call (no early termination across
  // blocks). Chosen by bench/render (docs/bench/render.md).
  int batch = 1;
  // Background the image is composited over (sRGB, 0..1).
  std::array<float, 3> background{0, 0, 0};
  // Entries of the transfer function's 1D texture.
  int tf_entries = 4096;
  // The brick pool's budget on the GPU, in bytes (0: default_pool_bytes of the context). The
  // pool never holds more slots than fit it; a cut with more blocks is drawn in passes that
  // each fill the pool (front to back, compositing carried across).
  int64_t pool_bytes = 0;
};

// The brick pool's default budget: half the video memory free now where the driver says
// (GlContext::free_video_memory_bytes), else kDefaultPoolBytes (llvmpipe: the pool is host
// memory, and 256 MiB holds 3,375 bricks of 32^3 u8 or i16).
inline constexpr int64_t kDefaultPoolBytes = int64_t{256} << 20;
int64_t default_pool_bytes(const GlContext& context);

struct FrameStats {
  int blocks = 0;           // in the cut
  int drawn = 0;            // drawn (not fully transparent under the transfer function)
  int uploaded = 0;         // copied into the brick pool for this frame
  int draw_calls = 0;
  int passes = 0;           // brick-pool fills: 1 while the cut fits the pool
  double upload_seconds = 0;  // making the cut resident (CPU side of the copies)
  double draw_seconds = 0;    // sorting, recording and finishing the GPU work
  // The sums over the parts of a frame drawn in parts (Renderer::draw_more).
  void add(const FrameStats& o) {
    blocks += o.blocks;
    drawn += o.drawn;
    uploaded += o.uploaded;
    draw_calls += o.draw_calls;
    passes += o.passes;
    upload_seconds += o.upload_seconds;
    draw_seconds += o.draw_seconds;
  }
};

class Renderer {
 public:
  // Errors: InvalidArgument (bad options), and those of building the shaders.
  static Result<std::unique_ptr<Renderer>> Create(GlContext& context, const VolumeGeometry& volume,
                                                  const RenderOptions& options);
  ~Renderer();

  const VolumeGeometry& volume() const { return volume_; }
  const RenderOptions& options() const { return options_; }
  void set_shading(bool on) { options_.shading = on; }
  void set_batch(int blocks) { options_.batch = blocks; }
  // Samples per leaf voxel (RenderOptions::sampling_rate); InvalidArgument outside [1, 64].
  Status set_sampling_rate(double rate);

  // Samples the transfer function over [lo, hi] (data units) into the 1D texture; values
  // outside take the end colours. REQUIRES lo < hi.
  Status set_transfer_function(const TransferFunction& tf, double lo, double hi);
  // The same with the domain of the transfer function's control points.
  Status set_transfer_function(const TransferFunction& tf);
  // The transfer function sampled once (storage/tf_tables.h), shared with the LOD, the
  // visibility and the errors: its texels go into the 1D texture (re-allocated when the
  // entry count differs from the last), and blocks are culled by its transparent().
  Status set_transfer_function(const TfTables& tables);
  const TfTables& tf_tables() const { return tf_tables_; }

  // The brick pool holds at least min(blocks, pool_limit()) blocks (grows, never shrinks;
  // growing drops what was resident). A frame with a larger cut grows it too, up to the limit.
  Status reserve(int blocks);
  // The most bricks the pool may hold: RenderOptions::pool_bytes over a brick's bytes on the
  // GPU, no more than one 3D texture of GL_MAX_3D_TEXTURE_SIZE holds, and in whole rows and
  // layers of the atlas (what an atlas at the budget holds).
  int pool_limit() const { return pool_limit_; }
  // Drops every resident brick (their voxels belong to a store no longer drawn).
  void forget_bricks() {
    if (pool_) pool_->clear();
  }
  const BrickPool* pool() const { return pool_.get(); }

  // Draws a cut. `blocks`: the views of its nodes (distinct ids, layout's brick dims and
  // the volume's dtype), in any order. Errors: InvalidArgument (size, views), and GL.
  // = begin_frame + draw_more. More blocks than pool_limit() are drawn in passes.
  Result<FrameStats> draw(const Camera& camera, const std::vector<BlockView>& blocks);

  // A cut in parts (streaming, render/frame.h): begin_frame clears the target; each
  // draw_more draws its blocks front to back *under* what the earlier parts left (the
  // target holds premultiplied colour and opacity in floats, and rays already opaque skip
  // the new blocks), so the parts of a front-to-back order — every block of part k in
  // front of or beside those of part k+1 — give the image of the whole cut drawn at once:
  // the same draw calls in the same order (bit-identical when the bricks sit in the same
  // atlas slots). The views need to live only during their draw_more call.
  // REQUIRES for draw_more: begin_frame with a camera of the same view and size.
  Status begin_frame(const Camera& camera);
  // in_order: `blocks` are front to back for this camera already (a part of front_to_back's
  // order, as a streamed frame draws them): drawn as given, not sorted again.
  Result<FrameStats> draw_more(const Camera& camera, const std::vector<BlockView>& blocks,
                               bool in_order = false);
  // Before the parts of a cut: its bricks resident now are marked most recently used
  // (BrickPool::touch, in the given order), so a cut that fits the pool loses none of them
  // to the uploads of its parts, and its bricks keep their slots (the image of one draw).
  void touch(const std::vector<NodeId>& cut) {
    if (pool_) pool_->touch(cut);
  }
  // `cut` in the order draw_more draws it (visibility_order.h for this camera's eye).
  std::vector<NodeId> front_to_back(const Camera& camera, const std::vector<NodeId>& cut) const;

  // Single-texture mode: the volume at full resolution with a one-voxel edge-replicated
  // border ((dims+2)^3 values of the dtype, x fastest), uploaded once.
  Status set_single_volume(const void* voxels_with_border);
  // Assembles that array from the leaf blocks of the whole volume.
  static Result<std::vector<uint8_t>> assemble_single_volume(const VolumeGeometry& volume,
                                                            const std::vector<BlockView>& leaves);
  Result<FrameStats> draw_single(const Camera& camera);

  // The last frame composited over the background (8-bit sRGB, top row first).
  Result<Image> read_image() const;
  // The last frame's premultiplied RGBA, top row first (width * height * 4 floats).
  Result<std::vector<float>> read_rgba() const;

  // The accumulation target (RGBA32F) and its framebuffer, for passes that build on a
  // frame (visibility estimation).
  GLuint color_texture() const { return color_.get(); }
  GLuint framebuffer() const { return fbo_.get(); }
  // The texture of the transfer function (1D, RGBA32F, tf_entries; rgb = colour, a =
  // optical depth -log2(1 - opacity) per min(spacing) of distance) and its value mapping:
  // coordinate = (data value - lo) / (hi - lo).
  GLuint transfer_texture() const { return tf_texture_.get(); }
  double tf_lo() const { return tf_lo_; }
  double tf_hi() const { return tf_hi_; }

 private:
  Renderer() = default;
  Status ensure_target(int width, int height);
  // The camera's eye in leaf-voxel coordinates (what visibility_order.h sorts by).
  Vec3 eye_leaf(const Camera& camera) const;
  // The capacity to ask BrickPool::Create for so that its atlas has at most `limit` slots.
  Result<int> atlas_ask_within(int limit) const;
  struct GpuBlock;
  Result<FrameStats> draw_blocks(const Camera& camera, const std::vector<GpuBlock>& blocks,
                                 GLuint volume_texture, const Dims3& texture_dims, int max_steps);
  // One brick-pool fill of draw_more: `views` front to back, at most the pool's capacity.
  Status draw_pass(const Camera& camera, const std::vector<const BlockView*>& views, FrameStats* stats);

  GlContext* context_ = nullptr;
  VolumeGeometry volume_;
  RenderOptions options_;
  Program program_;
  VertexArray vao_;
  Buffer blocks_buffer_;
  size_t blocks_buffer_bytes_ = 0;
  std::unique_ptr<BrickPool> pool_;
  int pool_limit_ = 1;  // the atlas's slots at the budget
  int pool_ask_ = 1;    // what BrickPool::Create is asked for to get them
  bool drawn_in_frame_ = false;  // a draw call since begin_frame (the next ones read the target)
  Texture tf_texture_;
  TfTables tf_tables_;
  double tf_lo_ = 0, tf_hi_ = 1;
  bool tf_set_ = false;
  Texture single_texture_;
  Framebuffer fbo_;
  Texture color_;
  int width_ = 0, height_ = 0;
};

// Premultiplied RGBA (width * height * 4 floats) composited over `background` into 8-bit
// sRGB: what read_image() makes of a frame, and what sort-last rendering (mpi/) makes of the
// composited frame.
Image over_background(const std::vector<float>& rgba, int width, int height,
                      const std::array<float, 3>& background);

}  // namespace voltree::render
