#include "render/renderer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <string>

#include "render/visibility_order.h"

namespace voltree::render {

// One block of a frame as the shaders read it (std430, shaders/block_common.glsl).
struct Renderer::GpuBlock {
  float box_lo[4];
  float box_hi[4];
  float tex_scale[4];
  float tex_offset[4];
  float clamp_lo[4];
  float clamp_hi[4];
};
static_assert(sizeof(float) * 24 == 96);

namespace {
using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}
double min_spacing(const Vec3& s) { return std::min({s.x, s.y, s.z}); }
double length(const Vec3& v) { return std::sqrt(v.x * v.x + v.y * v.y + v.z * v.z); }
}  // namespace

Vec3 VolumeGeometry::extent() const {
  const Dims3& d = layout.dims();
  return {static_cast<double>(d.x) * spacing.x, static_cast<double>(d.y) * spacing.y,
          static_cast<double>(d.z) * spacing.z};
}

Camera VolumeGeometry::camera(const View& view, int width, int height) const {
  if (!placed) return Camera::Orbit(view, extent(), width, height);
  return Camera::OrbitInWorld(view, extent(), local_to_world, width, height);
}

Mat4 local_to_world_of(const Orientation& o, const Dims3& dims, const Vec3& spacing) {
  const auto& m = o.voxel_to_world();  // row-major
  Mat4 w = Mat4::Identity();
  for (int c = 0; c < 3; ++c) {
    double norm = 0;
    for (int r = 0; r < 3; ++r) norm += m[4 * r + c] * m[4 * r + c];
    norm = std::sqrt(norm);
    for (int r = 0; r < 3; ++r) w.at(r, c) = norm > 0 ? m[4 * r + c] / norm : (r == c ? 1.0 : 0.0);
  }
  // The volume's centre: voxel (dims - 1) / 2 in the file, extent / 2 in the physical frame.
  for (int r = 0; r < 3; ++r) {
    double world = m[4 * r + 3], local = 0;
    for (int c = 0; c < 3; ++c) {
      world += m[4 * r + c] * (static_cast<double>(dims[c]) - 1) / 2;
      local += w.at(r, c) * static_cast<double>(dims[c]) * spacing[c] / 2;
    }
    w.at(r, 3) = world - local;
  }
  return w;
}

Renderer::~Renderer() = default;

Result<std::unique_ptr<Renderer>> Renderer::Create(GlContext& context, const VolumeGeometry& volume,
                                                   const RenderOptions& options) {
  if (!(options.sampling_rate >= 1.0) || options.sampling_rate > 64) {
    return Status::InvalidArgument("sampling rate must be within [1, 64] samples per voxel");
  }
  if (options.batch < 0) return Status::InvalidArgument("batch must be >= 0");
  if (options.pool_bytes < 0) return Status::InvalidArgument("brick pool budget must be >= 0 bytes");
  if (options.tf_entries < 2 || options.tf_entries > context.max_texture_size()) {
    return Status::InvalidArgument("transfer function texture: entries must be within [2, " +
                                   std::to_string(context.max_texture_size()) + "]");
  }
  if (volume.layout.levels() < 1) return Status::InvalidArgument("renderer: empty volume layout");
  if (!(volume.spacing.x > 0 && volume.spacing.y > 0 && volume.spacing.z > 0)) {
    return Status::InvalidArgument("renderer: voxel spacing must be positive");
  }
  std::unique_ptr<Renderer> r(new Renderer());
  r->context_ = &context;
  r->volume_ = volume;
  r->options_ = options;
  if (r->options_.pool_bytes == 0) r->options_.pool_bytes = default_pool_bytes(context);
  // The slots the budget pays for, within what one 3D texture can hold.
  const Dims3 brick = volume.layout.apron_dims();
  const int64_t brick_bytes = brick.count() * int64_t{texel_format(volume.dtype).gpu_bytes};
  const int64_t max3d = context.max_3d_texture_size();
  const int64_t fit = (max3d / brick.x) * (max3d / brick.y) * (max3d / brick.z);
  const int64_t paid = r->options_.pool_bytes / std::max<int64_t>(brick_bytes, 1);
  r->pool_limit_ = static_cast<int>(std::clamp<int64_t>(std::min(paid, fit), 1, int64_t{1} << 30));
  // What an atlas within that holds (whole rows and layers of slots): a part of a streamed
  // cut of pool_limit() blocks is then one pass.
  ASSIGN_OR_RETURN(r->pool_ask_, r->atlas_ask_within(r->pool_limit_));
  ASSIGN_OR_RETURN(const Dims3 grid, BrickPool::SlotGrid(brick, r->pool_ask_, context.max_3d_texture_size()));
  r->pool_limit_ = static_cast<int>(grid.count());
  ASSIGN_OR_RETURN(r->program_, Program::Build({{GL_VERTEX_SHADER, "raycast.vert.glsl"},
                                                {GL_FRAGMENT_SHADER, "raycast.frag.glsl"}}));
  r->vao_ = make_vertex_array();
  r->blocks_buffer_ = make_buffer();
  r->fbo_ = make_framebuffer();
  RETURN_IF_ERROR(check_gl("creating the renderer"));
  return r;
}

Status Renderer::set_transfer_function(const TransferFunction& tf) {
  return set_transfer_function(TfTables::Build(tf, options_.tf_entries));
}

Status Renderer::set_transfer_function(const TransferFunction& tf, double lo, double hi) {
  if (!(hi > lo) || !std::isfinite(lo) || !std::isfinite(hi)) {
    return Status::InvalidArgument("transfer function range must be finite with lo < hi");
  }
  return set_transfer_function(TfTables::Build(tf, lo, hi, options_.tf_entries));
}

Status Renderer::set_transfer_function(const TfTables& tables) {
  const int n = tables.entries();
  if (n < 2 || n > context_->max_texture_size()) {
    return Status::InvalidArgument("transfer function texture: entries must be within [2, " +
                                   std::to_string(context_->max_texture_size()) + "]");
  }
  if (n != tf_tables_.entries() || !tf_set_) {
    tf_texture_ = make_texture(GL_TEXTURE_1D);
    glTextureStorage1D(tf_texture_.get(), 1, GL_RGBA32F, n);
    glTextureParameteri(tf_texture_.get(), GL_TEXTURE_MIN_FILTER, GL_LINEAR);
    glTextureParameteri(tf_texture_.get(), GL_TEXTURE_MAG_FILTER, GL_LINEAR);
    glTextureParameteri(tf_texture_.get(), GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
  }
  // The texture's alpha holds the optical depth per reference length, -log2(1 - opacity)
  // (TfTables::texels), so that the shader's opacity correction is one exp2 per sample, and
  // interpolating it between entries interpolates extinction (what composes along a ray).
  static_assert(sizeof(Rgba) == 4 * sizeof(float));
  glTextureSubImage1D(tf_texture_.get(), 0, 0, n, GL_RGBA, GL_FLOAT, tables.texels().data());
  tf_tables_ = tables;
  tf_lo_ = tables.lo();
  tf_hi_ = tables.hi();
  tf_set_ = true;
  return check_gl("uploading the transfer function");
}

int64_t default_pool_bytes(const GlContext& context) {
  const int64_t free = context.free_video_memory_bytes();
  return free > 0 ? std::max<int64_t>(free / 2, int64_t{64} << 20) : kDefaultPoolBytes;
}

// The atlas rounds up to whole rows and layers of slots; at the budget that could pass it,
// so ask for fewer until the whole atlas fits. Returns what to ask for.
Result<int> Renderer::atlas_ask_within(int limit) const {
  int blocks = std::max(1, limit);
  for (;;) {
    ASSIGN_OR_RETURN(const Dims3 grid, BrickPool::SlotGrid(volume_.layout.apron_dims(), blocks,
                                                           context_->max_3d_texture_size()));
    const int64_t over = grid.count() - limit;
    if (over <= 0 || blocks == 1) return blocks;
    blocks = static_cast<int>(std::max<int64_t>(1, blocks - std::max<int64_t>(1, over / 2)));
  }
}

Status Renderer::reserve(int blocks) {
  blocks = std::max(1, std::min(blocks, pool_limit_));
  if (pool_ && pool_->capacity() >= blocks) return Status::Ok();
  ASSIGN_OR_RETURN(const Dims3 grid, BrickPool::SlotGrid(volume_.layout.apron_dims(), blocks,
                                                         context_->max_3d_texture_size()));
  if (grid.count() > pool_limit_) blocks = pool_ask_;  // an atlas of pool_limit_ slots
  pool_.reset();
  ASSIGN_OR_RETURN(pool_, BrickPool::Create(volume_.dtype, volume_.layout.apron_dims(),
                                            blocks, context_->max_3d_texture_size(),
                                            texel_map(volume_.dtype, volume_.value_min, volume_.value_max)));
  return Status::Ok();
}

Status Renderer::ensure_target(int width, int height) {
  const int max = context_->max_texture_size();
  if (width < 1 || height < 1 || width > max || height > max) {
    return Status::InvalidArgument("image size " + std::to_string(width) + "x" +
                                   std::to_string(height) + " is impossible: each side must be 1.." +
                                   std::to_string(max) + " pixels (GL_MAX_TEXTURE_SIZE)");
  }
  if (width == width_ && height == height_ && color_) return Status::Ok();
  color_ = make_texture(GL_TEXTURE_2D);
  check_gl("before the render target").ok();
  glTextureStorage2D(color_.get(), 1, GL_RGBA32F, width, height);
  RETURN_IF_ERROR(check_gl(("allocating a " + std::to_string(width) + "x" +
                            std::to_string(height) + " render target").c_str()));
  glTextureParameteri(color_.get(), GL_TEXTURE_MIN_FILTER, GL_NEAREST);
  glTextureParameteri(color_.get(), GL_TEXTURE_MAG_FILTER, GL_NEAREST);
  glNamedFramebufferTexture(fbo_.get(), GL_COLOR_ATTACHMENT0, color_.get(), 0);
  const GLenum status = glCheckNamedFramebufferStatus(fbo_.get(), GL_FRAMEBUFFER);
  if (status != GL_FRAMEBUFFER_COMPLETE) {
    color_.reset();
    return Status::Unsupported("RGBA32F render target is not framebuffer-complete (status 0x" +
                               std::to_string(status) + ")");
  }
  width_ = width;
  height_ = height;
  return Status::Ok();
}

Result<FrameStats> Renderer::draw(const Camera& camera, const std::vector<BlockView>& blocks) {
  RETURN_IF_ERROR(begin_frame(camera));
  return draw_more(camera, blocks);
}

Status Renderer::begin_frame(const Camera& camera) {
  if (!tf_set_) return Status::InvalidArgument("renderer: no transfer function set");
  RETURN_IF_ERROR(ensure_target(camera.width(), camera.height()));
  const float zero[4] = {0, 0, 0, 0};
  glClearNamedFramebufferfv(fbo_.get(), GL_COLOR, 0, zero);
  drawn_in_frame_ = false;
  return check_gl("clearing the render target");
}

Vec3 Renderer::eye_leaf(const Camera& camera) const {
  const Vec3& sp = volume_.spacing;
  return {camera.eye().x / sp.x, camera.eye().y / sp.y, camera.eye().z / sp.z};
}

std::vector<NodeId> Renderer::front_to_back(const Camera& camera, const std::vector<NodeId>& cut) const {
  const std::vector<size_t> order = render::front_to_back(volume_.layout, cut, eye_leaf(camera));
  std::vector<NodeId> sorted(order.size());
  for (size_t i = 0; i < order.size(); ++i) sorted[i] = cut[order[i]];
  return sorted;
}

Result<FrameStats> Renderer::draw_more(const Camera& camera, const std::vector<BlockView>& blocks,
                                       bool in_order) {
  if (!tf_set_) return Status::InvalidArgument("renderer: no transfer function set");
  if (!color_ || camera.width() != width_ || camera.height() != height_) {
    return Status::InvalidArgument("renderer: draw_more without begin_frame at this size");
  }
  const auto t_start = Clock::now();
  const Layout& layout = volume_.layout;

  std::vector<NodeId> ids(blocks.size());
  for (size_t i = 0; i < blocks.size(); ++i) {
    if (!layout.exists(blocks[i].id)) {
      return Status::InvalidArgument("renderer: block " + blocks[i].id.ToString() +
                                     " is not a node of this volume");
    }
    ids[i] = blocks[i].id;
  }
  std::vector<size_t> order;
  if (in_order) {
    order.resize(ids.size());
    for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  } else {
    order = render::front_to_back(layout, ids, eye_leaf(camera));
  }

  RETURN_IF_ERROR(reserve(static_cast<int>(std::min<size_t>(blocks.size(), size_t{1} << 30))));
  std::vector<const BlockView*> views(order.size());
  for (size_t i = 0; i < order.size(); ++i) views[i] = &blocks[order[i]];
  FrameStats stats;
  stats.blocks = static_cast<int>(blocks.size());
  // A cut larger than the pool: pool-sized passes, front to back. A pass's uploads may reuse
  // the slots the pass before drew from; GL orders a texture update after the draws issued
  // before it, so those draws still see their bricks.
  const size_t capacity = static_cast<size_t>(pool_->capacity());
  std::vector<const BlockView*> pass;
  for (size_t first = 0; first < views.size(); first += capacity) {
    const size_t count = std::min(capacity, views.size() - first);
    pass.assign(views.begin() + static_cast<std::ptrdiff_t>(first),
                views.begin() + static_cast<std::ptrdiff_t>(first + count));
    RETURN_IF_ERROR(draw_pass(camera, pass, &stats));
  }
  stats.draw_seconds = seconds_since(t_start) - stats.upload_seconds;
  return stats;
}

Status Renderer::draw_pass(const Camera& camera, const std::vector<const BlockView*>& views,
                           FrameStats* stats) {
  const Layout& layout = volume_.layout;
  const Vec3& sp = volume_.spacing;
  std::vector<int> slots;
  const BrickPool::Stats before = pool_->stats();
  const auto t_upload = Clock::now();
  RETURN_IF_ERROR(pool_->make_resident(views, &slots));
  stats->upload_seconds += seconds_since(t_upload);
  stats->uploaded += static_cast<int>(pool_->stats().uploads - before.uploads);
  ++stats->passes;

  const double leaf_step = min_spacing(sp) / options_.sampling_rate;
  const Dims3 brick = pool_->brick();
  std::vector<GpuBlock> gpu;
  gpu.reserve(views.size());
  for (size_t i = 0; i < views.size(); ++i) {
    const NodeId id = views[i]->id;
    // Skip blocks the transfer function makes fully transparent (apron included), by the
    // rule the LOD uses too (TfTables::transparent).
    const BrickPool::Range& range = pool_->value_range(slots[i]);
    if (tf_tables_.transparent(range.lo, range.hi)) continue;

    const int level = id.level();
    const double s = static_cast<double>(layout.scale(level));
    const Box3 tile = layout.tile(id);
    const Box3 wb = layout.world_box(id);
    const Int3 o = pool_->slot_origin(slots[i]);
    GpuBlock g{};
    for (int a = 0; a < 3; ++a) {
      g.box_lo[a] = static_cast<float>(static_cast<double>(wb.lo[a]) * sp[a]);
      g.box_hi[a] = static_cast<float>(static_cast<double>(wb.hi[a]) * sp[a]);
      g.tex_scale[a] = static_cast<float>(1.0 / (sp[a] * s));
      g.tex_offset[a] = static_cast<float>(static_cast<double>(o[a] + 1 - tile.lo[a]));
      g.clamp_lo[a] = static_cast<float>(static_cast<double>(o[a]) + 0.5);
      g.clamp_hi[a] = static_cast<float>(static_cast<double>(o[a] + brick[a]) - 0.5);
    }
    g.box_lo[3] = static_cast<float>(leaf_step * s);
    g.box_hi[3] = static_cast<float>(level);
    gpu.push_back(g);
  }
  stats->drawn += static_cast<int>(gpu.size());
  if (gpu.empty()) return Status::Ok();
  const Dims3& b = layout.block();
  const Vec3 block_extent{static_cast<double>(b.x) * sp.x, static_cast<double>(b.y) * sp.y,
                          static_cast<double>(b.z) * sp.z};
  const int max_steps = static_cast<int>(std::ceil(length(block_extent) / leaf_step)) + 4;
  ASSIGN_OR_RETURN(FrameStats d, draw_blocks(camera, gpu, pool_->texture(), pool_->atlas_dims(),
                                             max_steps));
  stats->draw_calls += d.draw_calls;
  return Status::Ok();
}

Result<FrameStats> Renderer::draw_blocks(const Camera& camera, const std::vector<GpuBlock>& blocks,
                                         GLuint volume_texture, const Dims3& texture_dims,
                                         int max_steps) {
  FrameStats stats;
  const size_t bytes = std::max<size_t>(blocks.size(), 1) * sizeof(GpuBlock);
  if (bytes > blocks_buffer_bytes_) {
    blocks_buffer_ = make_buffer();
    glNamedBufferStorage(blocks_buffer_.get(), static_cast<GLsizeiptr>(bytes), nullptr,
                         GL_DYNAMIC_STORAGE_BIT);
    blocks_buffer_bytes_ = bytes;
  }
  if (!blocks.empty()) {
    glNamedBufferSubData(blocks_buffer_.get(), 0, static_cast<GLsizeiptr>(blocks.size() * sizeof(GpuBlock)),
                         blocks.data());
  }
  glBindFramebuffer(GL_FRAMEBUFFER, fbo_.get());
  glViewport(0, 0, width_, height_);

  const GLuint p = program_.id();
  glUseProgram(p);
  glBindVertexArray(vao_.get());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 0, blocks_buffer_.get());
  glBindTextureUnit(0, volume_texture);
  glBindTextureUnit(1, tf_texture_.get());
  glBindTextureUnit(2, color_.get());
  const auto vp = camera.view_projection().to_float();
  const auto ivp = camera.inverse_view_projection().to_float();
  glProgramUniformMatrix4fv(p, program_.uniform("view_proj"), 1, GL_FALSE, vp.data());
  glProgramUniformMatrix4fv(p, program_.uniform("inv_view_proj"), 1, GL_FALSE, ivp.data());
  glProgramUniform3f(p, program_.uniform("eye"), static_cast<float>(camera.eye().x),
                     static_cast<float>(camera.eye().y), static_cast<float>(camera.eye().z));
  glProgramUniform2f(p, program_.uniform("viewport"), static_cast<float>(width_),
                     static_cast<float>(height_));
  glProgramUniform1i(p, program_.uniform("atlas"), 0);
  glProgramUniform1i(p, program_.uniform("tf"), 1);
  glProgramUniform1i(p, program_.uniform("accum"), 2);
  glProgramUniform3f(p, program_.uniform("atlas_inv_size"), static_cast<float>(1.0 / texture_dims.x),
                     static_cast<float>(1.0 / texture_dims.y), static_cast<float>(1.0 / texture_dims.z));
  glProgramUniform1f(p, program_.uniform("tf_size"), static_cast<float>(tf_tables_.entries()));
  // TF coordinate = (data value - lo) / (hi - lo), data value = texel * scale + offset.
  const TexelMap tm = texel_map(volume_.dtype, volume_.value_min, volume_.value_max);
  glProgramUniform2f(p, program_.uniform("value_map"), static_cast<float>(tm.scale / (tf_hi_ - tf_lo_)),
                     static_cast<float>((tm.offset - tf_lo_) / (tf_hi_ - tf_lo_)));
  glProgramUniform1f(p, program_.uniform("ref_length"),
                     static_cast<float>(min_spacing(volume_.spacing)));
  glProgramUniform1i(p, program_.uniform("shading"), options_.shading ? 1 : 0);
  glProgramUniform1f(p, program_.uniform("ert_threshold"), options_.ert_threshold);
  glProgramUniform1i(p, program_.uniform("max_steps"), max_steps);

  glDisable(GL_DEPTH_TEST);
  glDisable(GL_SCISSOR_TEST);
  glEnable(GL_CULL_FACE);
  glCullFace(GL_FRONT);
  glFrontFace(camera.mirrored() ? GL_CW : GL_CCW);  // a flipping world placement turns the winding
  glEnable(GL_BLEND);
  glBlendFunc(GL_ONE_MINUS_DST_ALPHA, GL_ONE);
  glBlendEquation(GL_FUNC_ADD);

  const GLint base_loc = program_.uniform("block_base");
  const GLint read_loc = program_.uniform("read_accum");
  const size_t n = blocks.size();
  const size_t batch = options_.batch > 0 ? static_cast<size_t>(options_.batch) : std::max<size_t>(n, 1);
  // An earlier part of the frame (begin_frame / draw_more) left its colour and opacity in
  // the target: these blocks read it, as every call after the first does.
  if (drawn_in_frame_ && n > 0) glTextureBarrier();
  for (size_t first = 0; first < n; first += batch) {
    const size_t count = std::min(batch, n - first);
    glProgramUniform1i(p, base_loc, static_cast<GLint>(first));
    glProgramUniform1i(p, read_loc, first > 0 || drawn_in_frame_ ? 1 : 0);
    glDrawArraysInstanced(GL_TRIANGLES, 0, 36, static_cast<GLsizei>(count));
    ++stats.draw_calls;
    // The next blocks read what these wrote (early ray termination across blocks).
    if (first + count < n) glTextureBarrier();
  }
  if (n > 0) drawn_in_frame_ = true;
  glDisable(GL_BLEND);
  glDisable(GL_CULL_FACE);
  glBindFramebuffer(GL_FRAMEBUFFER, 0);
  glFinish();
  RETURN_IF_ERROR(check_gl("ray casting"));
  return stats;
}

Status Renderer::set_single_volume(const void* voxels_with_border) {
  const Dims3& d = volume_.layout.dims();
  const Dims3 t{d.x + 2, d.y + 2, d.z + 2};
  const int max = context_->max_3d_texture_size();
  if (t.x > max || t.y > max || t.z > max) {
    return Status::ResourceExhausted("single-texture mode: " + t.ToString() +
                                     " exceeds GL_MAX_3D_TEXTURE_SIZE " + std::to_string(max));
  }
  // Same formats as the brick pool, so both modes see the same normalised values.
  const TexelFormat f = texel_format(volume_.dtype);
  single_texture_ = make_texture(GL_TEXTURE_3D);
  const GLuint tex = single_texture_.get();
  check_gl("before the single texture").ok();
  glTextureStorage3D(tex, 1, f.internal_format, static_cast<GLsizei>(t.x), static_cast<GLsizei>(t.y),
                     static_cast<GLsizei>(t.z));
  RETURN_IF_ERROR(check_gl(("single-texture mode: allocating " + t.ToString()).c_str()));
  const void* texels = voxels_with_border;
  std::vector<float> converted;
  if (texels_converted(volume_.dtype)) {
    converted.resize(static_cast<size_t>(t.count()));
    convert_to_texels(volume_.dtype, texel_map(volume_.dtype, volume_.value_min, volume_.value_max),
                      voxels_with_border, converted.size(), converted.data());
    texels = converted.data();
  }
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  glTextureSubImage3D(tex, 0, 0, 0, 0, static_cast<GLsizei>(t.x), static_cast<GLsizei>(t.y),
                      static_cast<GLsizei>(t.z), GL_RED, f.type, texels);
  glTextureParameteri(tex, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
  glTextureParameteri(tex, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
  glTextureParameteri(tex, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
  glTextureParameteri(tex, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
  glTextureParameteri(tex, GL_TEXTURE_WRAP_R, GL_CLAMP_TO_EDGE);
  return check_gl("single-texture mode: uploading the volume");
}

Result<std::vector<uint8_t>> Renderer::assemble_single_volume(const VolumeGeometry& volume,
                                                             const std::vector<BlockView>& leaves) {
  const Layout& layout = volume.layout;
  const Dims3& d = layout.dims();
  const int leaf = layout.leaf_level();
  if (static_cast<int64_t>(leaves.size()) != layout.grid(leaf).count()) {
    return Status::InvalidArgument("single-texture mode needs every leaf block: got " +
                                   std::to_string(leaves.size()) + ", the volume has " +
                                   std::to_string(layout.grid(leaf).count()));
  }
  const size_t es = dtype_size(volume.dtype);
  const Dims3 t{d.x + 2, d.y + 2, d.z + 2};
  std::vector<uint8_t> out(static_cast<size_t>(t.count()) * es);
  auto at = [&](int64_t x, int64_t y, int64_t z) {
    return (static_cast<size_t>(x) + static_cast<size_t>(t.x) * (y + static_cast<size_t>(t.y) * z)) * es;
  };
  for (const BlockView& v : leaves) {
    if (v.id.level() != leaf || !layout.exists(v.id) || v.dtype != volume.dtype ||
        !(v.dims == layout.apron_dims())) {
      return Status::InvalidArgument("single-texture mode: " + v.id.ToString() +
                                     " is not a leaf block of this volume");
    }
    const Box3 tile = layout.valid_tile(v.id);
    const Dims3 a = v.dims;
    const auto* src = static_cast<const uint8_t*>(v.voxels);
    for (int64_t z = tile.lo.z; z < tile.hi.z; ++z)
      for (int64_t y = tile.lo.y; y < tile.hi.y; ++y) {
        // Apron index of local voxel (0, y, z): (1, y - lo + 1, z - lo + 1).
        const size_t ly = static_cast<size_t>(y - tile.lo.y + 1), lz = static_cast<size_t>(z - tile.lo.z + 1);
        const size_t s = (1 + static_cast<size_t>(a.x) * (ly + static_cast<size_t>(a.y) * lz)) * es;
        std::memcpy(&out[at(tile.lo.x + 1, y + 1, z + 1)], src + s,
                    static_cast<size_t>(tile.hi.x - tile.lo.x) * es);
      }
  }
  // The border replicates the nearest edge voxel, as the store's aprons do.
  for (int64_t z = 0; z < t.z; ++z)
    for (int64_t y = 0; y < t.y; ++y) {
      const bool inner = z >= 1 && z <= d.z && y >= 1 && y <= d.y;
      for (int64_t x = 0; x < t.x; ++x) {
        if (inner && x >= 1 && x <= d.x) {
          x = d.x;  // skip to the far border
          continue;
        }
        const int64_t sx = std::clamp<int64_t>(x, 1, d.x), sy = std::clamp<int64_t>(y, 1, d.y),
                      sz = std::clamp<int64_t>(z, 1, d.z);
        std::memcpy(&out[at(x, y, z)], &out[at(sx, sy, sz)], es);
      }
    }
  return out;
}

Result<FrameStats> Renderer::draw_single(const Camera& camera) {
  if (!tf_set_) return Status::InvalidArgument("renderer: no transfer function set");
  if (!single_texture_) return Status::InvalidArgument("single-texture mode: no volume set");
  RETURN_IF_ERROR(begin_frame(camera));
  const auto t0 = Clock::now();
  const Vec3& sp = volume_.spacing;
  const Dims3& d = volume_.layout.dims();
  const double leaf_step = min_spacing(sp) / options_.sampling_rate;
  GpuBlock g{};
  for (int a = 0; a < 3; ++a) {
    g.box_lo[a] = 0;
    g.box_hi[a] = static_cast<float>(static_cast<double>(d[a]) * sp[a]);
    g.tex_scale[a] = static_cast<float>(1.0 / sp[a]);
    g.tex_offset[a] = 1;
    g.clamp_lo[a] = 0.5f;
    g.clamp_hi[a] = static_cast<float>(static_cast<double>(d[a]) + 1.5);
  }
  g.box_lo[3] = static_cast<float>(leaf_step);
  g.box_hi[3] = static_cast<float>(volume_.layout.leaf_level());
  const int max_steps = static_cast<int>(std::ceil(length(volume_.extent()) / leaf_step)) + 4;
  ASSIGN_OR_RETURN(FrameStats stats, draw_blocks(camera, {g}, single_texture_.get(),
                                                 {d.x + 2, d.y + 2, d.z + 2}, max_steps));
  stats.blocks = stats.drawn = stats.passes = 1;
  stats.draw_seconds = seconds_since(t0);
  return stats;
}

Result<std::vector<float>> Renderer::read_rgba() const {
  if (!color_) return Status::InvalidArgument("renderer: nothing drawn yet");
  std::vector<float> gl(static_cast<size_t>(width_) * height_ * 4);
  glGetTextureImage(color_.get(), 0, GL_RGBA, GL_FLOAT, static_cast<GLsizei>(gl.size() * sizeof(float)),
                    gl.data());
  RETURN_IF_ERROR(check_gl("reading the frame back"));
  // GL's first row is the bottom one.
  std::vector<float> out(gl.size());
  const size_t row = static_cast<size_t>(width_) * 4;
  for (int y = 0; y < height_; ++y) {
    std::memcpy(&out[static_cast<size_t>(y) * row], &gl[static_cast<size_t>(height_ - 1 - y) * row],
                row * sizeof(float));
  }
  return out;
}

Status Renderer::set_sampling_rate(double rate) {
  if (!(rate >= 1.0) || rate > 64) {
    return Status::InvalidArgument("sampling rate must be in [1, 64]");
  }
  options_.sampling_rate = rate;
  return Status::Ok();
}

Result<Image> Renderer::read_image() const {
  ASSIGN_OR_RETURN(std::vector<float> rgba, read_rgba());
  return over_background(rgba, width_, height_, options_.background);
}

Image over_background(const std::vector<float>& rgba, int width, int height,
                      const std::array<float, 3>& bg) {
  Image img;
  img.width = width;
  img.height = height;
  img.rgb.resize(static_cast<size_t>(width) * height * 3);
  for (size_t i = 0, n = static_cast<size_t>(width) * height; i < n; ++i) {
    const float a = rgba[4 * i + 3];
    for (int c = 0; c < 3; ++c) {
      const float v = rgba[4 * i + c] + (1.0f - a) * bg[c];
      img.rgb[3 * i + c] = static_cast<uint8_t>(std::lround(std::clamp(v, 0.0f, 1.0f) * 255.0f));
    }
  }
  return img;
}

}  // namespace voltree::render
