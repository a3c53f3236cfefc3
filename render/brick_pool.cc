#include "render/brick_pool.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <string>
#include <type_traits>
#include <unordered_set>

#include "storage/voxel.h"

namespace voltree::render {

namespace {
BrickPool::Range value_range_of(const BlockView& b) {
  const size_t n = static_cast<size_t>(b.dims.count());
  return dispatch_dtype(b.dtype, [&](auto tag) {
    using T = decltype(tag);
    const T* v = static_cast<const T*>(b.voxels);
    T lo = v[0], hi = v[0];
    for (size_t i = 1; i < n; ++i) {
      lo = std::min(lo, v[i]);
      hi = std::max(hi, v[i]);
    }
    return BrickPool::Range{static_cast<double>(lo), static_cast<double>(hi)};
  });
}

// The GL formats of the types uploaded as they are; the others are converted (brick_pool.h).
template <typename T>
constexpr bool kUploadedAsIs = std::is_same_v<T, uint8_t> || std::is_same_v<T, uint16_t> ||
                               std::is_same_v<T, int16_t> || std::is_same_v<T, float>;
}  // namespace

bool texels_converted(DataType t) {
  return dispatch_dtype(t, [](auto tag) { return !kUploadedAsIs<decltype(tag)>; });
}

TexelFormat texel_format(DataType t) {
  return dispatch_dtype(t, [](auto tag) -> TexelFormat {
    using T = decltype(tag);
    // u8 is stored in 16 bits (the upload widens it exactly, v/255 = 257v/65535): Mesa's
    // llvmpipe filters 8-bit textures in 8-bit arithmetic, which put a mean ΔE of 0.2-0.7
    // (max 6.8) on u8 volumes against an exact ray caster; the same data in 16 bits: 0.008.
    if constexpr (std::is_same_v<T, uint8_t>) return {GL_R16, GL_UNSIGNED_BYTE, 2};
    else if constexpr (std::is_same_v<T, uint16_t>) return {GL_R16, GL_UNSIGNED_SHORT, 2};
    else if constexpr (std::is_same_v<T, int16_t>) return {GL_R16_SNORM, GL_SHORT, 2};
    else return {GL_R32F, GL_FLOAT, 4};  // f32, and the converted types
  });
}

TexelMap texel_map(DataType t, double value_min, double value_max) {
  return dispatch_dtype(t, [&](auto tag) -> TexelMap {
    using T = decltype(tag);
    if constexpr (std::is_same_v<T, uint8_t>) return {255.0, 0};
    else if constexpr (std::is_same_v<T, uint16_t>) return {65535.0, 0};
    else if constexpr (std::is_same_v<T, int16_t>) return {32767.0, 0};
    else if constexpr (std::is_same_v<T, float>) return {1.0, 0};
    else {
      const double range = value_max - value_min;
      const double offset = std::isfinite(value_min) ? value_min : 0.0;
      return {std::isfinite(range) && range > 0 ? range : 1.0, offset};
    }
  });
}

void convert_to_texels(DataType t, const TexelMap& map, const void* voxels, size_t n, float* out) {
  dispatch_dtype(t, [&](auto tag) {
    using T = decltype(tag);
    const T* v = static_cast<const T*>(voxels);
    const double inv = 1.0 / map.scale;
    for (size_t i = 0; i < n; ++i) out[i] = static_cast<float>((static_cast<double>(v[i]) - map.offset) * inv);
  });
}

Result<Dims3> BrickPool::SlotGrid(Dims3 brick, int capacity, int max_3d_texture_size) {
  if (capacity < 1) return Status::InvalidArgument("brick pool: capacity must be >= 1");
  if (brick.x < 1 || brick.y < 1 || brick.z < 1) {
    return Status::InvalidArgument("brick pool: brick dims must be positive, got " + brick.ToString());
  }
  Dims3 per{max_3d_texture_size / brick.x, max_3d_texture_size / brick.y,
            max_3d_texture_size / brick.z};
  if (per.x < 1 || per.y < 1 || per.z < 1) {
    return Status::ResourceExhausted("brick pool: a brick of " + brick.ToString() +
                                     " exceeds GL_MAX_3D_TEXTURE_SIZE " +
                                     std::to_string(max_3d_texture_size));
  }
  // Near-cubic arrangement: fewer texels wasted on the last partial row/layer, and the
  // atlas stays within the limit per axis for the largest capacities.
  Dims3 slots;
  slots.x = std::min<int64_t>(per.x, static_cast<int64_t>(std::ceil(std::cbrt(capacity))));
  slots.y = std::min<int64_t>(
      per.y, static_cast<int64_t>(std::ceil(std::sqrt(static_cast<double>(capacity) / slots.x))));
  slots.z = (capacity + slots.x * slots.y - 1) / (slots.x * slots.y);
  if (slots.z > per.z) {
    // Fill x and y to the limit first, then see whether z fits.
    slots.x = per.x;
    slots.y = std::min<int64_t>(per.y, (capacity + per.x - 1) / per.x);
    slots.z = (capacity + slots.x * slots.y - 1) / (slots.x * slots.y);
    if (slots.z > per.z) {
      return Status::ResourceExhausted(
          "brick pool: " + std::to_string(capacity) + " bricks of " + brick.ToString() +
          " do not fit one 3D texture (GL_MAX_3D_TEXTURE_SIZE " +
          std::to_string(max_3d_texture_size) + ")");
    }
  }
  return slots;
}

Result<std::unique_ptr<BrickPool>> BrickPool::Create(DataType dtype, Dims3 brick, int capacity,
                                                     int max_3d_texture_size, TexelMap map) {
  ASSIGN_OR_RETURN(const Dims3 slots, SlotGrid(brick, capacity, max_3d_texture_size));
  std::unique_ptr<BrickPool> pool(new BrickPool());
  pool->dtype_ = dtype;
  pool->map_ = map;
  pool->brick_ = brick;
  pool->slots_ = slots;
  pool->capacity_ = static_cast<int>(slots.count());
  pool->texture_ = make_texture(GL_TEXTURE_3D);
  const GLuint tex = pool->texture_.get();
  const Dims3 a = pool->atlas_dims();
  check_gl("before brick pool").ok();  // drop stale errors
  glTextureStorage3D(tex, 1, texel_format(dtype).internal_format, static_cast<GLsizei>(a.x),
                     static_cast<GLsizei>(a.y), static_cast<GLsizei>(a.z));
  RETURN_IF_ERROR(check_gl(("brick pool: allocating a " + a.ToString() + " atlas").c_str()));
  glTextureParameteri(tex, GL_TEXTURE_MIN_FILTER, GL_LINEAR);
  glTextureParameteri(tex, GL_TEXTURE_MAG_FILTER, GL_LINEAR);
  glTextureParameteri(tex, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
  glTextureParameteri(tex, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
  glTextureParameteri(tex, GL_TEXTURE_WRAP_R, GL_CLAMP_TO_EDGE);
  pool->ranges_.resize(static_cast<size_t>(pool->capacity_));
  pool->free_.reserve(static_cast<size_t>(pool->capacity_));
  for (int s = pool->capacity_ - 1; s >= 0; --s) pool->free_.push_back(s);
  return pool;
}

Int3 BrickPool::slot_origin(int slot) const {
  const int64_t x = slot % slots_.x, y = (slot / slots_.x) % slots_.y,
                z = slot / (slots_.x * slots_.y);
  return {x * brick_.x, y * brick_.y, z * brick_.z};
}

void BrickPool::clear() {
  lru_.clear();
  table_.clear();
  free_.clear();
  for (int s = capacity_ - 1; s >= 0; --s) free_.push_back(s);
}

Status BrickPool::upload(const BlockView& v, int slot) {
  // A daemon's block is checked before and after it is read (BlockView::intact: its slot
  // reused under a lost lease); a failed check leaves the slot free, never a wrong brick.
  RETURN_IF_ERROR(v.check());
  const Int3 o = slot_origin(slot);
  const TexelFormat f = texel_format(dtype_);
  const auto t0 = std::chrono::steady_clock::now();
  const void* texels = v.voxels;
  if (texels_converted(dtype_)) {
    converted_.resize(static_cast<size_t>(brick_.count()));
    convert_to_texels(dtype_, map_, v.voxels, converted_.size(), converted_.data());
    texels = converted_.data();
  }
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  glTextureSubImage3D(texture_.get(), 0, static_cast<GLint>(o.x), static_cast<GLint>(o.y),
                      static_cast<GLint>(o.z), static_cast<GLsizei>(brick_.x),
                      static_cast<GLsizei>(brick_.y), static_cast<GLsizei>(brick_.z), GL_RED,
                      f.type, texels);
  stats_.upload_seconds +=
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  ++stats_.uploads;
  ranges_[static_cast<size_t>(slot)] = value_range_of(v);
  RETURN_IF_ERROR(check_gl(("uploading block " + v.id.ToString()).c_str()));
  return v.check();
}

void BrickPool::touch(const std::vector<NodeId>& ids) {
  for (NodeId id : ids) {
    auto it = table_.find(id);
    if (it != table_.end()) lru_.splice(lru_.begin(), lru_, it->second);
  }
}

Status BrickPool::make_resident(const std::vector<const BlockView*>& blocks,
                                std::vector<int>* slots) {
  if (blocks.size() > static_cast<size_t>(capacity_)) {
    return Status::InvalidArgument("brick pool: " + std::to_string(blocks.size()) +
                                   " blocks asked for, capacity " + std::to_string(capacity_));
  }
  slots->assign(blocks.size(), -1);
  // Pass 1: touch every resident block of this call, so that none of them is evicted below.
  std::unordered_set<NodeId> seen;
  seen.reserve(blocks.size() * 2);
  for (size_t i = 0; i < blocks.size(); ++i) {
    const BlockView& v = *blocks[i];
    if (!seen.insert(v.id).second) {
      return Status::InvalidArgument("brick pool: block " + v.id.ToString() + " asked for twice");
    }
    if (v.dtype != dtype_ || v.dims.x != brick_.x || v.dims.y != brick_.y || v.dims.z != brick_.z) {
      return Status::InvalidArgument("brick pool: block " + v.id.ToString() + " is " +
                                     dtype_name(v.dtype) + " " + v.dims.ToString() +
                                     ", the pool holds " + dtype_name(dtype_) + " " +
                                     brick_.ToString());
    }
    auto it = table_.find(v.id);
    if (v.voxels == nullptr && it == table_.end()) {
      return Status::InvalidArgument("brick pool: block " + v.id.ToString() + " has no voxels and is not resident");
    }
    if (it != table_.end()) {
      lru_.splice(lru_.begin(), lru_, it->second);
      (*slots)[i] = it->second->second;
      ++stats_.hits;
    }
  }
  // Pass 2: upload the missing ones into free slots or the least recently used ones.
  for (size_t i = 0; i < blocks.size(); ++i) {
    if ((*slots)[i] >= 0) continue;
    int slot;
    if (!free_.empty()) {
      slot = free_.back();
      free_.pop_back();
    } else {
      // The back is never a block of this call: they are all at the front and fewer than
      // capacity() blocks precede it.
      auto& victim = lru_.back();
      slot = victim.second;
      table_.erase(victim.first);
      lru_.pop_back();
      ++stats_.evictions;
    }
    Status st = upload(*blocks[i], slot);
    if (!st.ok()) {
      free_.push_back(slot);
      return st;
    }
    lru_.emplace_front(blocks[i]->id, slot);
    table_[blocks[i]->id] = lru_.begin();
    (*slots)[i] = slot;
  }
  return Status::Ok();
}

}  // namespace voltree::render
