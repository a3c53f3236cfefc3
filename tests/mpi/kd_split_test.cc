// The k-d split of a cut (mpi/kd_split.h) without MPI: every block on exactly one rank and
// inside that rank's box, the boxes disjoint and covering the volume, the cost balanced, and
// the visibility order a permutation that puts the eye's box first.
#include "mpi/kd_split.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <map>
#include <random>

namespace voltree::mpi {
namespace {

bool inside(const Box3& in, const Box3& box) {
  for (int a = 0; a < 3; ++a)
    if (in.lo[a] < box.lo[a] || in.hi[a] > box.hi[a]) return false;
  return true;
}
bool overlap(const Box3& a, const Box3& b) {
  for (int k = 0; k < 3; ++k)
    if (a.hi[k] <= b.lo[k] || b.hi[k] <= a.lo[k]) return false;
  return true;
}

// A mixed-level cut: the leaves of one octant of the root's children, the rest one level up.
std::vector<NodeId> mixed_cut(const Layout& layout) {
  std::vector<NodeId> cut;
  for (NodeId n : layout.level_nodes(layout.leaf_level() - 1)) {
    NodeId ch[8];
    const Int3 p = n.position();
    if (p.x < 2 && p.y < 2 && p.z < 2) {
      const int k = layout.children(n, ch);
      cut.insert(cut.end(), ch, ch + k);
    } else {
      cut.push_back(n);
    }
  }
  return cut;
}

TEST(KdSplit, PartitionsTheCutIntoDisjointBalancedBoxes) {
  const Layout layout(Dims3{200, 170, 90}, Dims3{16, 16, 16});
  const std::vector<NodeId> cut = mixed_cut(layout);
  std::mt19937 rng(7);
  std::vector<double> cost(cut.size());
  for (double& c : cost) c = 1 + std::uniform_real_distribution<double>(0, 3)(rng);
  double total = 0;
  for (double c : cost) total += c;
  for (int ranks : {1, 2, 3, 4, 7, 16}) {
    SCOPED_TRACE(ranks);
    const KdSplit s = kd_split(layout, cut, cost, ranks);
    ASSERT_EQ(s.ranks(), ranks);
    std::map<uint64_t, int> owner;
    for (int r = 0; r < ranks; ++r)
      for (NodeId n : s.blocks[r]) {
        EXPECT_TRUE(owner.emplace(n.raw(), r).second) << n.ToString() << " on two ranks";
        EXPECT_TRUE(inside(layout.world_box(n), s.boxes[r])) << n.ToString();
      }
    EXPECT_EQ(owner.size(), cut.size());
    int64_t volume = 0;
    for (int r = 0; r < ranks; ++r) {
      volume += s.boxes[r].size().count();
      for (int q = r + 1; q < ranks; ++q) EXPECT_FALSE(overlap(s.boxes[r], s.boxes[q])) << r << " " << q;
    }
    EXPECT_EQ(volume, layout.dims().count());
    // Balanced to within the coarsest block's cost per split level.
    std::map<uint64_t, double> cost_of;
    for (size_t i = 0; i < cut.size(); ++i) cost_of[cut[i].raw()] = cost[i];
    for (int r = 0; r < ranks; ++r) {
      double c = 0;
      for (NodeId n : s.blocks[r]) c += cost_of[n.raw()];
      EXPECT_NEAR(c, total / ranks, 0.25 * total / ranks + 4 * 8) << "rank " << r;
    }
    // Visibility order: a permutation, the eye's own box first.
    for (int trial = 0; trial < 20; ++trial) {
      const Vec3 eye{std::uniform_real_distribution<double>(0, 200)(rng),
                     std::uniform_real_distribution<double>(0, 170)(rng),
                     std::uniform_real_distribution<double>(0, 90)(rng)};
      std::vector<int> order = s.visibility_order(eye);
      ASSERT_EQ(order.size(), static_cast<size_t>(ranks));
      const Box3& first = s.boxes[order[0]];
      EXPECT_TRUE(eye.x >= first.lo.x && eye.x <= first.hi.x && eye.y >= first.lo.y && eye.y <= first.hi.y &&
                  eye.z >= first.lo.z && eye.z <= first.hi.z);
      std::sort(order.begin(), order.end());
      for (int r = 0; r < ranks; ++r) EXPECT_EQ(order[r], r);
    }
  }
}

// Front to back along the split axis: an eye far below every plane sees the ranks' boxes
// in increasing order of their low corners on that axis when they are split on it.
TEST(KdSplit, OrderFollowsTheEyeAcrossEachPlane) {
  const Layout layout(Dims3{256, 32, 32}, Dims3{32, 32, 32});  // a row of 8 leaves: x splits only
  const std::vector<NodeId> cut = layout.level_nodes(layout.leaf_level());
  const KdSplit s = kd_split(layout, cut, std::vector<double>(cut.size(), 1.0), 4);
  for (int r = 0; r < 4; ++r) EXPECT_EQ(s.blocks[r].size(), 2u) << r;
  auto lo_x = [&](int r) { return s.boxes[r].lo.x; };
  const std::vector<int> from_left = s.visibility_order(Vec3{-100, 16, 16});
  const std::vector<int> from_right = s.visibility_order(Vec3{400, 16, 16});
  for (int i = 0; i + 1 < 4; ++i) {
    EXPECT_LT(lo_x(from_left[i]), lo_x(from_left[i + 1]));
    EXPECT_GT(lo_x(from_right[i]), lo_x(from_right[i + 1]));
  }
}

// A cut of one block cannot be split: one rank draws it, the others nothing.
TEST(KdSplit, OneBlockGoesToOneRank) {
  const Layout layout(Dims3{64, 64, 64}, Dims3{32, 32, 32});
  const std::vector<NodeId> cut = {NodeId::Make(0, 0, 0, 0)};
  const KdSplit s = kd_split(layout, cut, {1.0}, 4);
  int holding = 0;
  for (int r = 0; r < 4; ++r) holding += !s.blocks[r].empty();
  EXPECT_EQ(holding, 1);
}

}  // namespace
}  // namespace voltree::mpi
