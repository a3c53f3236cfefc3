// BrickPool: the GPU-resident blocks of the cuts being drawn — one 3D texture (the atlas)
// cut into equal slots, each holding one node's voxels with the one-voxel apron
// ((bx+2) x (by+2) x (bz+2) texels, layout.h), and an LRU table NodeId -> slot.
//
// States of a block (see render/README.md):
//   absent ──make_resident──► resident (slot, uploaded once) ──LRU eviction──► absent
// A frame makes its whole cut resident at once; the blocks of that call are never evicted
// by it (they are the most recently used), so a cut of up to capacity() blocks always fits.
// Later frames only upload blocks they did not have: moving the view or the budget a little
// costs a few uploads, not a whole cut.
//
// Texel format, per store type, chosen so that the GPU filters the values it was given
// without a conversion pass on the CPU:
//   u8 -> GL_R16 (value / 255: widened exactly at upload, so filtering has 16 bits)
//   u16 -> GL_R16 (value / 65535)
//   i16 -> GL_R16_SNORM (value / 32767)   f32 -> GL_R32F (value)
//   i8, u32, i32, f64 -> GL_R32F ((value - min) / (max - min), converted at upload)
// The last four have no texture format that filters them as they are (integer textures
// do not filter, 8-bit signed normalised ones clamp -128 to -127 and filter in 8 bits on
// llvmpipe, and GL has no 64-bit float texture): they are converted on the CPU at upload,
// through the store's value range, so that the range lands on [0, 1] with float's 24 bits
// of precision whatever its magnitude (u32 values near 4e9 that differ by 1, f64 values
// near 1e10 that differ by 1e-3: subtracting the minimum in double first keeps them apart).
// texel_map() gives the way back: data value = texel * scale + offset. The ray caster maps
// data values onto the transfer function's texture with it.
//
// REQUIRES: a current GlContext; thread-compatible (one thread, the context's).
#pragma once

#include <epoxy/gl.h>

#include <cstdint>
#include <list>
#include <memory>
#include <unordered_map>
#include <vector>

#include "render/gl_objects.h"
#include "storage/block_source.h"
#include "storage/node_id.h"
#include "storage/status.h"
#include "storage/types.h"

namespace voltree::render {

// Data value = texel * scale + offset (see above).
struct TexelMap {
  double scale = 1, offset = 0;
};
// The map of a store type, given the store's value range (StoreMeta::value_min/max: used by
// the converted types only).
TexelMap texel_map(DataType t, double value_min, double value_max);
// Whether voxels of type t are converted to floats at upload (see above).
bool texels_converted(DataType t);
// n voxels of type t as the texels of `map`. REQUIRES: texels_converted(t).
void convert_to_texels(DataType t, const TexelMap& map, const void* voxels, size_t n, float* out);
// The GL internal format and upload type of a store type (see above).
struct TexelFormat {
  GLenum internal_format, type;
  int gpu_bytes;  // bytes per texel on the GPU
};
TexelFormat texel_format(DataType t);

class BrickPool {
 public:
  struct Stats {
    int64_t uploads = 0;     // blocks copied to the GPU
    int64_t hits = 0;        // blocks asked for that were resident
    int64_t evictions = 0;   // resident blocks dropped for others
    double upload_seconds = 0;  // wall time in glTextureSubImage3D calls (CPU side)
  };

  // An atlas of at least `capacity` slots of `brick` texels (apron included) each.
  // max_3d_texture_size: the driver's GL_MAX_3D_TEXTURE_SIZE (GlContext). Errors:
  // InvalidArgument (capacity < 1, brick not positive), ResourceExhausted (the atlas does
  // not fit the texture limits or GPU memory).
  // map: how the converted types' voxels become texels (texel_map; ignored by the others).
  static Result<std::unique_ptr<BrickPool>> Create(DataType dtype, Dims3 brick, int capacity,
                                                   int max_3d_texture_size, TexelMap map = {});
  // The slots per axis Create lays out for `capacity` (capacity() is their product, which
  // may exceed the capacity asked for by part of a row or layer). Errors: as Create's.
  static Result<Dims3> SlotGrid(Dims3 brick, int capacity, int max_3d_texture_size);

  DataType dtype() const { return dtype_; }
  const Dims3& brick() const { return brick_; }
  int capacity() const { return capacity_; }
  // Slots per axis and the atlas size in texels.
  const Dims3& slots() const { return slots_; }
  Dims3 atlas_dims() const { return {slots_.x * brick_.x, slots_.y * brick_.y, slots_.z * brick_.z}; }
  GLuint texture() const { return texture_.get(); }
  // The texel of the atlas where slot `slot`'s brick starts.
  Int3 slot_origin(int slot) const;

  // Makes every block resident and sets (*slots)[i] to the slot of blocks[i]. Uploads only
  // blocks that are not resident; evicts least recently used blocks not in this call.
  // A view without voxels stands for a brick that is resident already (a progressive
  // frame's stand-in whose lease was released, render/frame.cc): it is drawn from its slot.
  // REQUIRES: distinct ids, blocks.size() <= capacity(), every view of dtype() and of
  // brick() dims. Errors: InvalidArgument (violations, a view without voxels that is not
  // resident), ResourceExhausted/Internal (GL).
  Status make_resident(const std::vector<const BlockView*>& blocks, std::vector<int>* slots);

  // The smallest and largest data value of the brick in `slot`, apron included (every
  // value a sample inside the block can interpolate from), measured at upload.
  struct Range { double lo = 0, hi = 0; };
  const Range& value_range(int slot) const { return ranges_[static_cast<size_t>(slot)]; }

  // Marks the resident ones of `ids` most recently used, in that order (the last one at
  // the front); the others are ignored. A cut drawn in parts touches all of it first, so
  // that while it fits the pool, no part evicts a brick a later part draws.
  void touch(const std::vector<NodeId>& ids);
  // Is the block resident now (no LRU update)?
  bool resident(NodeId id) const { return table_.count(id) != 0; }
  size_t resident_count() const { return table_.size(); }
  // Drops every block (e.g. when the store changes).
  void clear();

  const Stats& stats() const { return stats_; }
  void reset_stats() { stats_ = {}; }

 private:
  BrickPool() = default;
  Status upload(const BlockView& v, int slot);

  DataType dtype_ = DataType::kU8;
  TexelMap map_;
  std::vector<float> converted_;  // one brick's texels, for the converted types
  Dims3 brick_, slots_;
  int capacity_ = 0;
  Texture texture_;
  // LRU: most recently used at the front. Each entry: (id, slot).
  std::list<std::pair<NodeId, int>> lru_;
  std::unordered_map<NodeId, std::list<std::pair<NodeId, int>>::iterator> table_;
  std::vector<int> free_;
  std::vector<Range> ranges_;  // by slot
  Stats stats_;
};

}  // namespace voltree::render
