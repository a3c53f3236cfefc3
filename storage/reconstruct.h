// Reconstruction: a node id -> its voxels, with the one-voxel apron (layout.h), in the
// store's data type, (bx+2)(by+2)(bz+2) values, x fastest. Lossless: at threshold 0 the
// voxels are bit-identical to the imported volume (clamped at its edges).
//
// The store holds each voxel once (formats 3 and 4): a node's coefficients give its interior,
// and the apron is assembled from the interiors of the up to 26 neighbours at its level.
// Those come from a bounded cache of recently rebuilt interiors, shared by every thread;
// a neighbour not in it is rebuilt (from its parent's interior, also cached). Rebuilding
// a region — a LOD cut, a level, a whole tree — therefore decodes each node about once.
// Format-2 stores carry the apron beside the coefficients and are read as they are.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <vector>

#include "storage/node_id.h"
#include "storage/status.h"
#include "storage/store.h"

namespace voltree {

class Reconstructor {
 public:
  static constexpr size_t kDefaultNeighbourCacheBytes = size_t{64} << 20;

  // The store must outlive the reconstructor. neighbour_cache_bytes bounds the cache of
  // rebuilt interiors that aprons are assembled from (0: none; every neighbour rebuilt).
  explicit Reconstructor(const Store& store, size_t neighbour_cache_bytes = kDefaultNeighbourCacheBytes);
  ~Reconstructor();
  Reconstructor(const Reconstructor&) = delete;
  Reconstructor& operator=(const Reconstructor&) = delete;

  // Bytes of one node's voxels with the apron.
  size_t block_bytes() const { return block_bytes_; }

  // Rebuilds node n, apron included, from its parent's voxels (the parent's interior is
  // what is read; a block from this function or its cache is fine). REQUIRES:
  // parent_voxels holds parent(n), or is nullptr when n is the root; out has block_bytes().
  // Thread-safe.
  Status from_parent(NodeId n, const void* parent_voxels, void* out) const;

  // Rebuilds node n, its ancestors' interiors coming from the cache (or rebuilt into it).
  // Thread-safe.
  Status reconstruct(NodeId n, void* out) const;

  // Forgets the cached interiors (keeping their memory for reuse): the next rebuilds
  // start cold. Thread-safe.
  void drop_cache() const;

  struct Stats {
    uint64_t decoded = 0;           // nodes decoded from their coefficients
    uint64_t indirect_decoded = 0;  // of which for an apron or an ancestor, not asked for
    uint64_t cache_hits = 0;        // interiors found in the cache
    uint64_t clamped_aprons = 0;    // blocks served with a clamped apron (a damaged neighbour)
  };
  Stats stats() const;

  // A damaged neighbour (its values, or an ancestor's, fail their checksum) costs a block
  // only the apron on that side: the block is served with that part of its apron clamped
  // to its own boundary voxels (as at the volume's edge), and `listener` hears of it once
  // per (block, damaged neighbour). The damaged node itself, and its descendants, which
  // are rebuilt from it, still fail with Corruption. Set before use; called from the
  // rebuilding threads.
  using DamageListener = std::function<void(NodeId block, NodeId damaged_neighbour)>;
  void set_damage_listener(DamageListener listener) { damage_listener_ = std::move(listener); }

 private:
  class InteriorCache;
  class Claim;
  // What the cache keeps of a rebuilt node: a constant node's value; else its six
  // boundary planes (what the neighbours' aprons copy, contiguous) and, for a node that
  // was rebuilt for a neighbour or that is a parent, all its voxels.
  using Buffer = std::shared_ptr<std::vector<char>>;
  struct Block {
    bool constant = false;
    double value = 0;
    Buffer voxels;  // apron layout, the apron unset; null if constant or faces only
    Buffer faces;   // x = 0, x = bx-1, y = 0, y = by-1, z = 0, z = bz-1 planes; null if constant
  };
  using Interior = std::shared_ptr<const Block>;

  // Decodes non-constant n's interior (format 2: and its stored apron) into out.
  Status decode(NodeId n, const NodeRecord& rec, const void* parent_voxels, void* out) const;
  // n's interior: from the cache, or rebuilt from its parent's (also cached).
  // With wait false, returns null at once when another thread is rebuilding n.
  Result<Interior> interior(NodeId n, bool wait = true) const;
  // Writes the apron of out (whose interior is n's) from the neighbours' interiors.
  // self_constant: n is constant with `value` (and its apron is filled with it).
  template <typename T>
  Status fill_apron(NodeId n, bool self_constant, double value, T* out) const;
  // Fills b.faces from the voxels v (apron layout).
  void extract_faces(const void* v, Block* b) const;
  // What a child's decode reads of its parent's entry; nullptr if it kept no voxels.
  const void* parent_voxels(const Block& p) const;

  const Store& store_;
  size_t block_bytes_;
  bool apron_stored_;  // format 2
  DamageListener damage_listener_;
  std::unique_ptr<InteriorCache> cache_;
  mutable std::atomic<uint64_t> decoded_{0}, indirect_decoded_{0}, clamped_aprons_{0};
};

// The interior voxel (x, y, z) of a block with apron; -1 and b are apron positions.
inline int64_t apron_index(const Dims3& block, int64_t x, int64_t y, int64_t z) {
  return (x + 1) + (block.x + 2) * ((y + 1) + (block.y + 2) * (z + 1));
}

}  // namespace voltree
