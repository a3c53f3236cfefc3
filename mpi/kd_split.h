// The k-d split of an LOD cut among ranks for sort-last rendering (voltree-mpi render).
//
// The volume is cut by axis-aligned planes into one convex box per rank, recursively: a
// box of n ranks is split into boxes of n/2 and n - n/2 ranks by the plane, on any axis,
// that divides the blocks' cost closest to that ratio, among the planes that cross no block
// of the cut (the cut's nodes are octree tiles, so the coarsest node's faces always give
// one). Each rank ray-casts its box's blocks into a full-size premultiplied image; the box
// tree gives the visibility order of the ranks exactly (at each split, the side that holds
// the eye first: two convex boxes separated by a plane are seen through that plane only
// from the eye's side), so blending the ranks' images front to back in that order is the
// front-to-back "over" of every block, the image one rank draws.
//
// Pure and deterministic: every rank computes the same split from the same cut and costs.
#pragma once

#include <cstdint>
#include <vector>

#include "storage/layout.h"
#include "storage/node_id.h"
#include "storage/types.h"

namespace voltree::mpi {

struct KdSplit {
  // The cut's nodes of each rank (ranks() entries), in the order given.
  std::vector<std::vector<NodeId>> blocks;
  // Each rank's box in leaf voxels (the bounds of the split planes, not of its blocks).
  std::vector<Box3> boxes;
  // The tree: inner nodes split `axis` at `plane` (leaf voxels); children index `nodes`,
  // or are leaves (-1 - rank).
  struct Node {
    int axis = 0;
    int64_t plane = 0;
    int below = 0, above = 0;  // below: the side with coordinates < plane
  };
  std::vector<Node> nodes;  // nodes[0] is the root; empty for one rank
  int ranks() const { return static_cast<int>(blocks.size()); }
  // The ranks nearest first for an eye at `eye_leaf` (leaf-voxel coordinates).
  std::vector<int> visibility_order(const Vec3& eye_leaf) const;
};

// Splits `cut` (non-overlapping nodes of `layout`) among `ranks` (>= 1). cost[i] is the
// weight of cut[i] (>= 0).
KdSplit kd_split(const Layout& layout, const std::vector<NodeId>& cut, const std::vector<double>& cost,
                 int ranks);

}  // namespace voltree::mpi
