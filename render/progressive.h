// Progressive drawing (issue 15 item 4): a frame draws what is resident now. A block of the
// cut that is not here yet is stood in for by resident finer blocks that cover its region,
// up to kStandInDepth levels below it (an older cut's: after a TF edit or a zoom out the
// last cut is finer in places), else by its nearest resident ancestor, which covers its
// region at a coarser level; the cut's blocks under that ancestor are then not drawn (the
// drawn set must not overlap), until the missing one arrives.
#pragma once

#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "storage/block_source.h"
#include "storage/layout.h"
#include "storage/node_id.h"

namespace voltree::render {

inline constexpr int kStandInDepth = 3;

struct StandInCut {
  std::vector<BlockView> draw;  // distinct, non-overlapping
  int missing = 0;              // blocks of the cut not drawn themselves
  int stand_ins = 0;            // finer blocks and ancestors drawn in their place
  int finer = 0;                // blocks of the cut stood in for by finer ones
  int uncovered = 0;            // blocks of the cut with no resident ancestor (not drawn)
};

// The drawable cut for `cut` (non-overlapping nodes) from the `resident` views.
StandInCut stand_in_cut(const Layout& layout, const std::vector<NodeId>& cut,
                        const std::unordered_map<NodeId, BlockView>& resident);

// A cut that keeps clear of damaged blocks (Lease::failed: blocks the store cannot give
// back, with everything rebuilt from them). A node of `cut` that is damaged, or lies under a
// damaged node, is replaced by the parent of the coarsest damaged node above it, which
// covers its region one level coarser; the cut's other nodes under that parent are then
// dropped (it covers them). The damaged root has no parent: its region cannot be drawn,
// and its nodes are dropped. The result is a cut again (non-overlapping), in the order of
// the first node each entry stands for.
struct DamageAvoided {
  std::vector<NodeId> cut;
  int replaced = 0;  // nodes of the cut dropped for a parent standing in
  int lost = 0;      // nodes of the cut under a damaged root: not drawn
};
DamageAvoided around_damage(const Layout& layout, const std::vector<NodeId>& cut,
                            const std::unordered_set<NodeId>& damaged);

}  // namespace voltree::render
