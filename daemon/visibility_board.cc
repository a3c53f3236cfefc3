#include "daemon/visibility_board.h"

#include <algorithm>
#include <cstring>
#include <set>
#include <unordered_map>

namespace voltree::daemon {

void VisibilityBoard::publish(uint64_t conn, uint32_t dataset,
                              const client::wire::VisibilityEntry* entries, uint32_t count) {
  auto& v = published_[{conn, dataset}];
  v.clear();
  v.reserve(count);
  for (uint32_t i = 0; i < count; ++i) {
    client::wire::VisibilityEntry e;
    std::memcpy(&e, entries + i, sizeof(e));  // the wire array is packed, maybe unaligned
    if (e.value > 0) v.emplace_back(NodeId(e.node), e.value);
  }
  if (v.empty()) published_.erase({conn, dataset});
  ++version_;
}

void VisibilityBoard::forget(uint64_t conn) {
  auto it = published_.lower_bound({conn, 0});
  bool changed = false;
  while (it != published_.end() && it->first.first == conn) {
    it = published_.erase(it);
    changed = true;
  }
  if (changed) ++version_;
}

std::vector<uint32_t> VisibilityBoard::datasets() const {
  std::set<uint32_t> s;
  for (const auto& [k, v] : published_) s.insert(k.second);
  return {s.begin(), s.end()};
}

std::vector<std::pair<NodeId, float>> VisibilityBoard::top(uint32_t dataset, size_t max) const {
  std::unordered_map<NodeId, float> sum;
  for (const auto& [k, v] : published_) {
    if (k.second != dataset) continue;
    for (const auto& [n, x] : v) sum[n] += x;
  }
  std::vector<std::pair<NodeId, float>> out(sum.begin(), sum.end());
  auto better = [](const auto& a, const auto& b) {
    return a.second != b.second ? a.second > b.second : a.first < b.first;
  };
  size_t keep = std::min(max, out.size());
  std::partial_sort(out.begin(), out.begin() + keep, out.end(), better);
  out.resize(keep);
  return out;
}

}  // namespace voltree::daemon
