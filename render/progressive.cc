#include "render/progressive.h"

#include <unordered_set>

namespace voltree::render {

namespace {

// Appends to *cover resident descendants of n, at most `depth` levels below it, that
// together cover its region (each child resident itself or covered so, recursively); false,
// and *cover as it was, when they do not.
bool descendants_cover(const Layout& layout, NodeId n, int depth,
                       const std::unordered_map<NodeId, BlockView>& resident, std::vector<NodeId>* cover) {
  NodeId kids[8];
  const int count = layout.children(n, kids);
  if (count == 0 || depth <= 0) return false;
  const size_t before = cover->size();
  for (int k = 0; k < count; ++k) {
    if (resident.contains(kids[k])) {
      cover->push_back(kids[k]);
    } else if (!descendants_cover(layout, kids[k], depth - 1, resident, cover)) {
      cover->resize(before);
      return false;
    }
  }
  return true;
}

}  // namespace

StandInCut stand_in_cut(const Layout& layout, const std::vector<NodeId>& cut,
                        const std::unordered_map<NodeId, BlockView>& resident) {
  StandInCut out;
  // Every block of the cut: itself; else finer resident blocks that cover it (an older
  // cut's, after an edit or a zoom out); else its nearest resident ancestor.
  std::unordered_set<NodeId> chosen, stand_ins, selves;
  chosen.reserve(cut.size());
  std::vector<NodeId> cover;
  for (NodeId n : cut) {
    if (resident.contains(n)) {
      selves.insert(n);
      chosen.insert(n);
      continue;
    }
    cover.clear();
    if (descendants_cover(layout, n, kStandInDepth, resident, &cover)) {
      for (NodeId d : cover) {
        chosen.insert(d);
        stand_ins.insert(d);
      }
      ++out.finer;
      continue;
    }
    NodeId a = n;
    while (!resident.contains(a) && a.level() > 0) a = layout.parent(a);
    if (!resident.contains(a)) {
      ++out.uncovered;
      continue;
    }
    stand_ins.insert(a);
    chosen.insert(a);
  }
  // An ancestor standing in covers the blocks of the cut below it (and finer ones standing
  // in there): keep the topmost.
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

DamageAvoided around_damage(const Layout& layout, const std::vector<NodeId>& cut,
                            const std::unordered_set<NodeId>& damaged) {
  DamageAvoided out;
  if (damaged.empty()) {
    out.cut = cut;
    return out;
  }
  // The entry standing for each node: itself, or the parent of its coarsest damaged
  // ancestor-or-self (none under a damaged root).
  std::vector<NodeId> entry(cut.size());
  std::vector<char> lost(cut.size(), 0);
  std::unordered_set<NodeId> parents;
  for (size_t i = 0; i < cut.size(); ++i) {
    NodeId coarsest;
    bool under = false;
    for (NodeId a = cut[i];; a = layout.parent(a)) {
      if (damaged.contains(a)) coarsest = a, under = true;
      if (a.level() == 0) break;
    }
    if (!under) {
      entry[i] = cut[i];
    } else if (coarsest.level() == 0) {
      lost[i] = 1;
    } else {
      entry[i] = layout.parent(coarsest);
      parents.insert(entry[i]);
    }
  }
  // Keep an entry unless a stand-in parent above it covers it; each stand-in once.
  std::unordered_set<NodeId> placed;
  for (size_t i = 0; i < cut.size(); ++i) {
    if (lost[i]) {
      ++out.lost;
      continue;
    }
    const NodeId e = entry[i];
    NodeId cover = e;
    for (NodeId a = e; a.level() > 0;) {
      a = layout.parent(a);
      if (parents.contains(a)) cover = a;
    }
    if (cover != cut[i]) ++out.replaced;
    if (placed.insert(cover).second) out.cut.push_back(cover);
  }
  return out;
}

}  // namespace voltree::render
