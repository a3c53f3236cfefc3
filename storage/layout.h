// Layout: the geometry of a wavelet tree — which nodes exist, what each one covers.
//
// The volume (dims, at full resolution) is level L-1 (the leaves); level l holds the
// volume at 1/2^(L-1-l) resolution, with valid extent level_dims(l) = ceil(dims/2^(L-1-l))
// per axis. Each level is tiled by blocks of `block` voxels; a node is one tile that
// intersects the valid extent. Level 0 has exactly one node, the root.
//
// A node's canonical voxels are its level's values over its tile, with voxels beyond the
// valid extent clamped to the nearest valid one (edge replication). With the apron, a
// node's voxels are the tile grown by one voxel on every side, clamped the same way:
// (bx+2)(by+2)(bz+2) values, x fastest — the layout every block view in voltree uses.
// The renderer draws a node over exactly its tile (in level voxels: [lo, hi)), sampling
// positions in [-0.5, b-0.5] of the tile, which the apron makes seamless.
//
// Voxel centres: level-l voxel p covers leaf voxels [p*s, (p+1)*s) with s = 2^(L-1-l),
// so its centre is at (p + 0.5)*s in leaf-voxel units (Haar low-pass = mean of a pair).
#pragma once

#include <cstdint>
#include <vector>

#include "storage/node_id.h"
#include "storage/types.h"

namespace voltree {

class Layout {
 public:
  Layout() = default;
  // REQUIRES: dims and block positive; block even on every axis.
  Layout(Dims3 dims, Dims3 block);

  const Dims3& dims() const { return dims_; }
  const Dims3& block() const { return block_; }
  int levels() const { return levels_; }
  int leaf_level() const { return levels_ - 1; }

  // Voxels of one node with the apron, and without.
  int64_t voxels_with_apron() const { return (block_.x + 2) * (block_.y + 2) * (block_.z + 2); }
  int64_t voxels_per_block() const { return block_.count(); }
  Dims3 apron_dims() const { return {block_.x + 2, block_.y + 2, block_.z + 2}; }

  // Leaf voxels per level voxel along each axis at level l: 2^(L-1-l).
  int64_t scale(int level) const { return int64_t{1} << (levels_ - 1 - level); }
  Dims3 level_dims(int level) const;  // valid extent at level l
  Dims3 grid(int level) const;        // blocks per axis at level l

  bool exists(NodeId n) const;
  NodeId root() const { return NodeId::Make(0, 0, 0, 0); }
  // REQUIRES: n.level() > 0.
  NodeId parent(NodeId n) const;
  // Octant (0..7, bit0 = x, bit1 = y, bit2 = z) of n within its parent.
  static int octant(NodeId n);
  // Existing children, in octant order; returns how many (0 for leaves).
  int children(NodeId n, NodeId out[8]) const;
  bool is_leaf(NodeId n) const { return n.level() == leaf_level(); }

  // The node's tile in its level's voxel coordinates (may extend past level_dims).
  Box3 tile(NodeId n) const;
  // The part of the tile inside the valid extent.
  Box3 valid_tile(NodeId n) const;
  // The tile in leaf-voxel (full resolution) units, clipped to the volume: [lo, hi).
  Box3 world_box(NodeId n) const;

  // Every existing node of a level, in Morton (key) order.
  std::vector<NodeId> level_nodes(int level) const;
  int64_t node_count() const;

 private:
  Dims3 dims_, block_;
  int levels_ = 0;
};

}  // namespace voltree
