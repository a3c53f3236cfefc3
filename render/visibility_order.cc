#include "render/visibility_order.h"

#include <unordered_map>
#include <unordered_set>

namespace voltree::render {

std::vector<size_t> front_to_back(const Layout& layout, const std::vector<NodeId>& cut,
                                  const Vec3& eye_leaf) {
  std::unordered_map<NodeId, size_t> in_cut;
  std::unordered_set<NodeId> ancestors;  // proper ancestors of cut nodes
  std::vector<size_t> foreign;
  in_cut.reserve(cut.size() * 2);
  for (size_t i = 0; i < cut.size(); ++i) {
    if (!layout.exists(cut[i])) {
      foreign.push_back(i);
      continue;
    }
    in_cut.emplace(cut[i], i);
    for (NodeId n = cut[i]; n.level() > 0;) {
      n = layout.parent(n);
      if (!ancestors.insert(n).second) break;
    }
  }
  std::vector<size_t> order;
  order.reserve(cut.size());
  // Depth-first with an explicit stack; children pushed in reverse visiting order.
  std::vector<NodeId> stack{layout.root()};
  while (!stack.empty()) {
    const NodeId n = stack.back();
    stack.pop_back();
    if (auto it = in_cut.find(n); it != in_cut.end()) {
      order.push_back(it->second);
      continue;  // a cut node's descendants are not in a valid cut
    }
    if (!ancestors.count(n)) continue;
    // Split planes of n: where its high-octant children start, in leaf voxels.
    const int child_level = n.level() + 1;
    const int64_t s = layout.scale(child_level);
    const Int3 p = n.position();
    const Dims3& b = layout.block();
    int mask = 0;
    for (int a = 0; a < 3; ++a) {
      const double split = static_cast<double>((2 * p[a] + 1) * b[a] * s);
      if (eye_leaf[a] >= split) mask |= 1 << a;
    }
    NodeId kids[8];
    const int k = layout.children(n, kids);
    NodeId by_octant[8];
    bool has[8] = {};
    for (int i = 0; i < k; ++i) {
      const int o = Layout::octant(kids[i]);
      by_octant[o] = kids[i];
      has[o] = true;
    }
    for (int i = 7; i >= 0; --i) {
      const int o = i ^ mask;
      if (has[o]) stack.push_back(by_octant[o]);
    }
  }
  // Nodes under another cut node (not a valid cut) are never reached: keep them, last.
  if (order.size() + foreign.size() < cut.size()) {
    std::vector<bool> seen(cut.size(), false);
    for (size_t i : order) seen[i] = true;
    for (size_t i : foreign) seen[i] = true;
    for (size_t i = 0; i < cut.size(); ++i)
      if (!seen[i]) foreign.push_back(i);
  }
  order.insert(order.end(), foreign.begin(), foreign.end());
  return order;
}

}  // namespace voltree::render
