// Front-to-back (visibility) order of an LOD cut.
//
// A cut is a set of tree nodes whose world boxes do not overlap (each leaf voxel covered
// at most once). Sorting blocks of different sizes by the distance of their centres is not
// a visibility order; the octree gives one exactly: at every node, visit the children in
// the order i ^ m, i = 0..7, where m is the octant of the eye relative to the node's split
// planes. A child can hide another only if it is on the eye's side of every plane that
// separates them, so its octant index xor m is a bitwise subset of the other's — and
// therefore smaller. This holds for perspective and parallel projection alike.
#pragma once

#include <cstddef>
#include <vector>

#include "storage/layout.h"
#include "storage/node_id.h"
#include "storage/types.h"

namespace voltree::render {

// Indices into `cut`, nearest first, for an eye at `eye_leaf` (leaf-voxel coordinates:
// physical position / spacing). Nodes of the cut that are not in `layout` come last in
// their given order, and so do nodes lying under another node of the cut. Cost: O(|cut| * levels).
std::vector<size_t> front_to_back(const Layout& layout, const std::vector<NodeId>& cut,
                                  const Vec3& eye_leaf);

}  // namespace voltree::render
