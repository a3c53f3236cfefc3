// SlotTable: the RAM tier's bookkeeping — which block each segment slot holds, its state,
// its pins and its LFU word. The voxels live in the segment (segment.h); this table lives
// in the daemon's private memory and only the server thread touches it (not thread-safe).
//
// A slot's states (daemon/README.md has the whole block state machine):
//
//   kFree ──allocate──► kFilling ──mark_ready──► kReady ──(unpinned, LFU victim)──► kFilling
//     ▲                    │                        │                    (for another block)
//     └──────release───────┴───────release──────────┘
//
// Only kReady slots are handed to clients; a pinned slot (pins > 0) is never chosen as a
// victim. Keys are (dataset, node); a key is in the index from allocate until release or
// eviction, so that concurrent requests for a block being filled find its slot.
//
// Entry (32 bytes in memory, not shared):
//   key.dataset u32 | key.node u64 | lfu u64 (lfu.h) | last_visit u64 | stamp u64 |
//   pins u32 | state u8 | job u32
#pragma once

#include <cstdint>
#include <optional>
#include <unordered_map>
#include <vector>

#include "daemon/lfu.h"
#include "storage/node_id.h"

namespace voltree::daemon {

struct BlockKey {
  uint32_t dataset = 0;
  NodeId node;
  bool operator==(const BlockKey&) const = default;
};
struct BlockKeyHash {
  size_t operator()(const BlockKey& k) const noexcept {
    uint64_t x = (k.node.raw() ^ (uint64_t{k.dataset} << 59) ^ k.dataset) * 0x9E3779B97F4A7C15ull;
    return static_cast<size_t>(x ^ (x >> 31));
  }
};

inline constexpr uint32_t kNoSlot = 0xffffffffu;
inline constexpr uint32_t kNoJob = 0xffffffffu;

// BlockKey -> slot, open addressing with linear probing, at most half full (the table
// holds at most one entry per slot), deletion by backward shift (no tombstones). Every
// acquire looks up each block of its cut here, so the entries are 16 bytes, four to a
// cache line, instead of std::unordered_map's node per entry.
class FlatIndex {
 public:
  explicit FlatIndex(uint32_t max_entries) {
    size_t cap = 16;
    while (cap < 2 * size_t{max_entries}) cap *= 2;
    mask_ = cap - 1;
    e_.assign(cap, Entry{});
  }
  uint32_t find(const BlockKey& k) const {
    for (size_t i = home(k);; i = (i + 1) & mask_) {
      const Entry& e = e_[i];
      if (e.slot == kNoSlot) return kNoSlot;
      if (e.node == k.node.raw() && e.dataset == k.dataset) return e.slot;
    }
  }
  // REQUIRES: k absent, fewer than max_entries entries.
  void insert(const BlockKey& k, uint32_t slot) {
    size_t i = home(k);
    while (e_[i].slot != kNoSlot) i = (i + 1) & mask_;
    e_[i] = Entry{k.node.raw(), k.dataset, slot};
  }
  void erase(const BlockKey& k) {
    size_t i = home(k);
    for (;; i = (i + 1) & mask_) {
      if (e_[i].slot == kNoSlot) return;
      if (e_[i].node == k.node.raw() && e_[i].dataset == k.dataset) break;
    }
    // Shift back the entries after i that probed past it, so that no lookup stops early.
    for (size_t j = (i + 1) & mask_; e_[j].slot != kNoSlot; j = (j + 1) & mask_) {
      size_t h = home(BlockKey{e_[j].dataset, NodeId(e_[j].node)});
      bool between = i <= j ? (i < h && h <= j) : (i < h || h <= j);
      if (!between) {
        e_[i] = e_[j];
        i = j;
      }
    }
    e_[i].slot = kNoSlot;
  }

 private:
  struct Entry {
    uint64_t node = 0;
    uint32_t dataset = 0;
    uint32_t slot = kNoSlot;
  };
  size_t home(const BlockKey& k) const { return BlockKeyHash()(k) & mask_; }
  size_t mask_ = 0;
  std::vector<Entry> e_;
};

enum class SlotState : uint8_t { kFree = 0, kFilling = 1, kReady = 2 };

class SlotTable {
 public:
  struct Slot {
    BlockKey key;
    uint64_t lfu = 0;
    uint64_t last_visit = 0;  // visit clock value of the last visit (LRU tie-break)
    uint64_t stamp = 0;       // bumped on every change that matters to the eviction pool
    uint32_t pins = 0;
    uint32_t job = kNoJob;    // the job filling this slot (kFilling)
    SlotState state = SlotState::kFree;
  };

  // What allocate() took the slot from: nothing (a free slot) or an evicted block, whose
  // key and LFU word the caller spills to the disk tier.
  struct Allocation {
    uint32_t slot = kNoSlot;
    bool evicted = false;
    BlockKey victim;
    uint64_t victim_lfu = 0;
  };

  SlotTable(uint32_t slot_count, LfuParams params);

  uint32_t slot_count() const { return static_cast<uint32_t>(slots_.size()); }
  const Slot& slot(uint32_t i) const { return slots_[i]; }

  // The slot holding or filling `key`, or kNoSlot.
  uint32_t find(const BlockKey& key) const { return index_.find(key); }

  // Takes a free slot, or evicts the LFU victim among ready, unpinned slots whose rank is
  // below `max_victim_rank` (prefetch passes a bound so that it never evicts visited
  // blocks). The slot is kFilling for `key` with LFU word `lfu` and indexed.
  // REQUIRES: key not in the table. Returns nullopt when every slot is pinned or filling.
  std::optional<Allocation> allocate(const BlockKey& key, uint64_t lfu, uint32_t now,
                                     uint32_t max_victim_rank = 0xffffffffu);

  // kFilling -> kReady.
  void mark_ready(uint32_t slot);
  // Frees the slot (a rebuild that failed, or a dataset going away); REQUIRES: no pins.
  void release(uint32_t slot);

  void set_job(uint32_t slot, uint32_t job) { slots_[slot].job = job; }
  void set_lfu(uint32_t slot, uint64_t lfu) {
    slots_[slot].lfu = lfu;
    ++slots_[slot].stamp;
  }

  // A visit (the block is in an acquired cut).
  void visit(uint32_t slot, uint32_t now) {
    Slot& s = slots_[slot];
    s.lfu = lfu_visit(s.lfu, now, params_);
    s.last_visit = ++visit_clock_;
    ++s.stamp;
  }
  void pin(uint32_t slot) {
    Slot& s = slots_[slot];
    if (s.pins++ == 0) ++pinned_;
    ++s.stamp;
  }
  void unpin(uint32_t slot) {
    Slot& s = slots_[slot];
    if (--s.pins == 0) --pinned_;
    ++s.stamp;
  }

  uint32_t free_slots() const { return static_cast<uint32_t>(free_.size()); }
  uint32_t ready_slots() const { return ready_; }
  uint32_t pinned_slots() const { return pinned_; }
  uint64_t evictions() const { return evictions_; }

  // Calls fn(slot index, Slot) for each kReady slot (stats, tests).
  template <typename Fn>
  void for_each_ready(Fn&& fn) const {
    for (uint32_t i = 0; i < slots_.size(); ++i) {
      if (slots_[i].state == SlotState::kReady) fn(i, slots_[i]);
    }
  }

 private:
  std::optional<uint32_t> pick_victim(uint32_t now, uint32_t max_rank);

  LfuParams params_;
  std::vector<Slot> slots_;
  std::vector<uint32_t> free_;  // LIFO
  FlatIndex index_;
  EvictionPool pool_;
  uint64_t visit_clock_ = 0;
  uint32_t ready_ = 0, pinned_ = 0;
  uint64_t evictions_ = 0;
};

}  // namespace voltree::daemon
