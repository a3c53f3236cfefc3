#include "storage/layout.h"

#include <algorithm>

namespace voltree {
namespace {
int64_t ceil_div(int64_t a, int64_t b) { return (a + b - 1) / b; }
}  // namespace

Layout::Layout(Dims3 dims, Dims3 block) : dims_(dims), block_(block) {
  levels_ = 1;
  for (;;) {
    Dims3 d0 = level_dims(0);
    if (d0.x <= block_.x && d0.y <= block_.y && d0.z <= block_.z) break;
    ++levels_;
  }
}

Dims3 Layout::level_dims(int level) const {
  int64_t s = scale(level);
  return {ceil_div(dims_.x, s), ceil_div(dims_.y, s), ceil_div(dims_.z, s)};
}

Dims3 Layout::grid(int level) const {
  Dims3 d = level_dims(level);
  return {ceil_div(d.x, block_.x), ceil_div(d.y, block_.y), ceil_div(d.z, block_.z)};
}

bool Layout::exists(NodeId n) const {
  int l = n.level();
  if (l < 0 || l >= levels_) return false;
  Int3 p = n.position();
  Dims3 g = grid(l);
  if (p.x >= g.x || p.y >= g.y || p.z >= g.z) return false;
  return NodeId::Make(l, p.x, p.y, p.z) == n;
}

NodeId Layout::parent(NodeId n) const {
  Int3 p = n.position();
  return NodeId::Make(n.level() - 1, p.x / 2, p.y / 2, p.z / 2);
}

int Layout::octant(NodeId n) {
  Int3 p = n.position();
  return static_cast<int>((p.x & 1) | ((p.y & 1) << 1) | ((p.z & 1) << 2));
}

int Layout::children(NodeId n, NodeId out[8]) const {
  if (n.level() >= leaf_level()) return 0;
  Int3 p = n.position();
  Dims3 g = grid(n.level() + 1);
  int k = 0;
  for (int o = 0; o < 8; ++o) {
    int64_t cx = 2 * p.x + (o & 1), cy = 2 * p.y + ((o >> 1) & 1), cz = 2 * p.z + ((o >> 2) & 1);
    if (cx < g.x && cy < g.y && cz < g.z) out[k++] = NodeId::Make(n.level() + 1, cx, cy, cz);
  }
  return k;
}

Box3 Layout::tile(NodeId n) const {
  Int3 p = n.position();
  Int3 lo{p.x * block_.x, p.y * block_.y, p.z * block_.z};
  return {lo, {lo.x + block_.x, lo.y + block_.y, lo.z + block_.z}};
}

Box3 Layout::valid_tile(NodeId n) const {
  Box3 t = tile(n);
  Dims3 d = level_dims(n.level());
  for (int a = 0; a < 3; ++a) t.hi[a] = std::min(t.hi[a], d[a]);
  return t;
}

Box3 Layout::world_box(NodeId n) const {
  Box3 t = tile(n);
  int64_t s = scale(n.level());
  Box3 w;
  for (int a = 0; a < 3; ++a) {
    w.lo[a] = std::min(t.lo[a] * s, dims_[a]);
    w.hi[a] = std::min(t.hi[a] * s, dims_[a]);
  }
  return w;
}

std::vector<NodeId> Layout::level_nodes(int level) const {
  Dims3 g = grid(level);
  std::vector<NodeId> out;
  out.reserve(static_cast<size_t>(g.count()));
  for (int64_t z = 0; z < g.z; ++z)
    for (int64_t y = 0; y < g.y; ++y)
      for (int64_t x = 0; x < g.x; ++x) out.push_back(NodeId::Make(level, x, y, z));
  std::sort(out.begin(), out.end());
  return out;
}

int64_t Layout::node_count() const {
  int64_t n = 0;
  for (int l = 0; l < levels_; ++l) n += grid(l).count();
  return n;
}

}  // namespace voltree
