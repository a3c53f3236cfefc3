// Reconstruction: a node id -> its voxels, with the one-voxel apron (layout.h), in the
// store's data type, (bx+2)(by+2)(bz+2) values, x fastest. Lossless: at threshold 0 the
// voxels are bit-identical to the imported volume (clamped at its edges).
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "storage/node_id.h"
#include "storage/status.h"
#include "storage/store.h"

namespace voltree {

class Reconstructor {
 public:
  // The store must outlive the reconstructor.
  explicit Reconstructor(const Store& store);

  // Bytes of one node's voxels with the apron.
  size_t block_bytes() const { return block_bytes_; }

  // Rebuilds node n from its parent's voxels (with apron, as this function writes them).
  // REQUIRES: parent_voxels holds parent(n), or is nullptr when n is the root; out has
  // block_bytes(). Thread-safe.
  Status from_parent(NodeId n, const void* parent_voxels, void* out) const;

  // Rebuilds node n from the root down its parent chain. Thread-safe; costs one decode per
  // level — callers with a cache should use from_parent with the cached parent.
  Status reconstruct(NodeId n, void* out) const;

 private:
  const Store& store_;
  size_t block_bytes_;
};

// The interior voxel (x, y, z) of a block with apron; -1 and b are apron positions.
inline int64_t apron_index(const Dims3& block, int64_t x, int64_t y, int64_t z) {
  return (x + 1) + (block.x + 2) * ((y + 1) + (block.y + 2) * (z + 1));
}

}  // namespace voltree
