// BlockCounts: a count per block (BlockKey -> count > 0), what the server counts leases in
// (daemon/README.md, "Capacity"): per connection, how many of its lease entries name each
// block; over all connections, how many connections hold each block. Both change once per
// block of every acquire and release (a warm 1000-block cut is acquired in ~100 us), so
// this is open addressing with linear probing, at most half full, grown by doubling, with
// deletion by backward shift: no allocation per block, as std::unordered_map's node would
// be. Server thread only.
#pragma once

#include <cstdint>
#include <vector>

#include "daemon/slot_table.h"

namespace voltree::daemon {

class BlockCounts {
 public:
  size_t size() const { return size_; }
  // The sum of the weights of the blocks counted (each block's weight given when it came:
  // its cost in bytes, daemon/README.md "Slot size classes").
  uint64_t weight() const { return weight_; }
  bool empty() const { return size_ == 0; }
  bool contains(const BlockKey& k) const {
    if (e_.empty()) return false;
    for (size_t i = home(k);; i = (i + 1) & mask_) {
      if (e_[i].count == 0) return false;
      if (e_[i].node == k.node.raw() && e_[i].dataset == k.dataset) return true;
    }
  }
  // Returns the count after the increment (1: the block is new here).
  uint32_t increment(const BlockKey& k, uint64_t w = 1) {
    if (2 * (size_ + 1) > e_.size()) grow();
    size_t i = home(k);
    for (; e_[i].count != 0; i = (i + 1) & mask_) {
      if (e_[i].node == k.node.raw() && e_[i].dataset == k.dataset) return ++e_[i].count;
    }
    e_[i] = Entry{k.node.raw(), k.dataset, 1};
    ++size_;
    weight_ += w;
    return 1;
  }
  static constexpr uint32_t kAbsent = 0xffffffffu;
  // Returns the count after the decrement (0: the block is gone from here), or kAbsent
  // for a block not counted.
  // REQUIRES: w is the weight it was counted with.
  uint32_t decrement(const BlockKey& k, uint64_t w = 1) {
    if (e_.empty()) return kAbsent;
    size_t i = home(k);
    for (;; i = (i + 1) & mask_) {
      if (e_[i].count == 0) return kAbsent;
      if (e_[i].node == k.node.raw() && e_[i].dataset == k.dataset) break;
    }
    if (--e_[i].count > 0) return e_[i].count;
    --size_;
    weight_ -= w;
    // Shift back the entries after i that probed past it, so that no lookup stops early.
    for (size_t j = (i + 1) & mask_; e_[j].count != 0; j = (j + 1) & mask_) {
      const size_t h = home(BlockKey{e_[j].dataset, NodeId(e_[j].node)});
      const bool between = i <= j ? (i < h && h <= j) : (i < h || h <= j);
      if (!between) {
        e_[i] = e_[j];
        i = j;
      }
    }
    e_[i].count = 0;
    return 0;
  }

 private:
  struct Entry {
    uint64_t node = 0;
    uint32_t dataset = 0;
    uint32_t count = 0;  // 0: empty
  };
  size_t home(const BlockKey& k) const { return BlockKeyHash()(k) & mask_; }
  void grow() {
    std::vector<Entry> old = std::move(e_);
    e_.assign(old.empty() ? 64 : 2 * old.size(), Entry{});
    mask_ = e_.size() - 1;
    for (const Entry& o : old) {
      if (o.count == 0) continue;
      size_t i = home(BlockKey{o.dataset, NodeId(o.node)});
      while (e_[i].count != 0) i = (i + 1) & mask_;
      e_[i] = o;
    }
  }
  std::vector<Entry> e_;
  size_t mask_ = 0, size_ = 0;
  uint64_t weight_ = 0;
};

}  // namespace voltree::daemon
