#include "render/progressive.h"

#include <unordered_set>

namespace voltree::render {

StandInCut stand_in_cut(const Layout& layout, const std::vector<NodeId>& cut,
                        const std::unordered_map<NodeId, BlockView>& resident) {
  StandInCut out;
  // The nearest resident ancestor-or-self of every block of the cut.
  std::unordered_set<NodeId> chosen, stand_ins, selves;
  chosen.reserve(cut.size());
  for (NodeId n : cut) {
    NodeId a = n;
    while (!resident.contains(a) && a.level() > 0) a = layout.parent(a);
    if (!resident.contains(a)) {
      ++out.uncovered;
      continue;
    }
    (a == n ? selves : stand_ins).insert(a);
    chosen.insert(a);
  }
  // An ancestor standing in covers the blocks of the cut below it: keep the topmost.
  out.draw.reserve(chosen.size());
  int drawn_selves = 0;
  for (NodeId n : chosen) {
    bool covered = false;
    for (NodeId a = n; a.level() > 0 && !covered;) {
      a = layout.parent(a);
      covered = chosen.contains(a);
    }
    if (covered) continue;
    out.draw.push_back(resident.at(n));
    if (stand_ins.contains(n)) ++out.stand_ins;
    if (selves.contains(n)) ++drawn_selves;
  }
  out.missing = static_cast<int>(cut.size()) - drawn_selves;
  return out;
}

}  // namespace voltree::render
