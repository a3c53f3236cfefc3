#include "mpi/kd_split.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

namespace voltree::mpi {
namespace {

struct Item {
  Box3 box;      // leaf voxels
  double cost;
  size_t index;  // into the cut
};

struct Plane {
  bool found = false;
  int axis = 0;
  int64_t at = 0;
  double miss = std::numeric_limits<double>::infinity();  // |cost below - target|
};

// The plane on `axis` that crosses no item and puts the cost closest to `target` below it.
// Candidates are the items' faces; a face at p crosses no item when every item lies wholly
// on one side: sorted by low face, p is valid iff the items with lo < p all have hi <= p.
void best_plane_on_axis(std::vector<Item>& items, int axis, const Box3& box, double target, Plane* best) {
  std::sort(items.begin(), items.end(), [axis](const Item& a, const Item& b) {
    return a.box.lo[axis] != b.box.lo[axis] ? a.box.lo[axis] < b.box.lo[axis] : a.index < b.index;
  });
  double below = 0;
  int64_t reach = std::numeric_limits<int64_t>::min();  // max hi of the items below p
  for (size_t i = 0; i <= items.size(); ++i) {
    const int64_t p = i < items.size() ? items[i].box.lo[axis] : box.hi[axis];
    if (i == 0 || items[i - 1].box.lo[axis] != p) {
      // Every item before i is below p; valid when none reaches past it.
      const bool valid = reach <= p && p > box.lo[axis] && p < box.hi[axis];
      const double miss = std::abs(below - target);
      if (valid && miss < best->miss) *best = Plane{true, axis, p, miss};
    }
    if (i < items.size()) {
      below += items[i].cost;
      reach = std::max(reach, items[i].box.hi[axis]);
    }
  }
}

int split(const std::vector<NodeId>& cut, std::vector<Item> items, const Box3& box, int rank0, int ranks,
          KdSplit* out) {
  if (ranks == 1) {
    // In the cut's order (the sorts below reorder the items).
    std::sort(items.begin(), items.end(), [](const Item& a, const Item& b) { return a.index < b.index; });
    for (const Item& it : items) out->blocks[rank0].push_back(cut[it.index]);
    out->boxes[rank0] = box;
    return -1 - rank0;
  }
  const int below_ranks = ranks / 2;
  double total = 0;
  for (const Item& it : items) total += it.cost;
  const double target = total * below_ranks / ranks;
  // Longest axis first: of two planes that balance equally well the one across the longer
  // side keeps the boxes compact (smaller images to blend where they are culled).
  int axes[3] = {0, 1, 2};
  const Dims3 size = box.size();
  std::stable_sort(axes, axes + 3, [&](int a, int b) { return size[a] > size[b]; });
  Plane best;
  for (int axis : axes) best_plane_on_axis(items, axis, box, target, &best);
  if (!best.found) {  // nothing to cut between (one block, or none): halve the box
    best = Plane{true, axes[0], box.lo[axes[0]] + std::max<int64_t>(size[axes[0]] / 2, 1), 0};
  }
  std::vector<Item> lo, hi;
  for (const Item& it : items) (it.box.hi[best.axis] <= best.at ? lo : hi).push_back(it);
  Box3 lo_box = box, hi_box = box;
  lo_box.hi[best.axis] = best.at;
  hi_box.lo[best.axis] = best.at;
  const int node = static_cast<int>(out->nodes.size());
  out->nodes.push_back({best.axis, best.at, 0, 0});
  const int below = split(cut, std::move(lo), lo_box, rank0, below_ranks, out);
  const int above = split(cut, std::move(hi), hi_box, rank0 + below_ranks, ranks - below_ranks, out);
  out->nodes[node].below = below;
  out->nodes[node].above = above;
  return node;
}

void order_from(const KdSplit& s, int node, const Vec3& eye, std::vector<int>* order) {
  if (node < 0) {
    order->push_back(-1 - node);
    return;
  }
  const KdSplit::Node& n = s.nodes[node];
  const double e = n.axis == 0 ? eye.x : (n.axis == 1 ? eye.y : eye.z);
  const bool eye_below = e < static_cast<double>(n.plane);
  order_from(s, eye_below ? n.below : n.above, eye, order);
  order_from(s, eye_below ? n.above : n.below, eye, order);
}

}  // namespace

std::vector<int> KdSplit::visibility_order(const Vec3& eye_leaf) const {
  std::vector<int> order;
  if (nodes.empty()) {
    for (int r = 0; r < ranks(); ++r) order.push_back(r);
    return order;
  }
  order_from(*this, 0, eye_leaf, &order);
  return order;
}

KdSplit kd_split(const Layout& layout, const std::vector<NodeId>& cut, const std::vector<double>& cost,
                 int ranks) {
  KdSplit out;
  out.blocks.resize(static_cast<size_t>(std::max(ranks, 1)));
  out.boxes.resize(out.blocks.size());
  std::vector<Item> items(cut.size());
  for (size_t i = 0; i < cut.size(); ++i) items[i] = {layout.world_box(cut[i]), cost[i], i};
  const Box3 volume{{0, 0, 0}, layout.dims()};
  split(cut, std::move(items), volume, 0, static_cast<int>(out.blocks.size()), &out);
  return out;
}

}  // namespace voltree::mpi
