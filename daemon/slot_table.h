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
#include "daemon/segment.h"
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

// Slot size classes (daemon/README.md, "Slot size classes"): the slots live in chunks of
// one size (segment.h, SlotPlan); a chunk holds the slots of one class, is given to a class
// when that class has no free slot, and changes class when the LFU victim is in a chunk of
// another class: the chunk's blocks are all evicted (each must be unpinned and ready) and
// its bytes become slots of the class that needs one. Slot ids are fixed per chunk
// (chunk * ids_per_chunk + j); an id whose j is past its chunk's class holds nothing.
class SlotTable {
 public:
  struct Slot {
    BlockKey key;
    uint64_t lfu = 0;
    uint64_t last_visit = 0;  // visit clock value of the last visit (LRU tie-break)
    uint64_t stamp = 0;       // bumped on every change that matters to the eviction pool
    uint32_t pins = 0;
    uint32_t job = kNoJob;    // the job filling this slot (kFilling)
    uint32_t free_pos = kNoSlot;  // index in its class's free list (kFree slots)
    uint32_t chunk = 0;           // id / ids per chunk, kept: pins count per chunk
    SlotState state = SlotState::kFree;
  };

  // A block evicted to make room: the caller spills it to the disk tier (its bytes are at
  // `offset` in the segment until the slot's new block is written) and changes the
  // generation of `slot`.
  struct Victim {
    BlockKey key;
    uint64_t lfu = 0;
    uint32_t slot = kNoSlot;
    uint64_t offset = 0;
  };
  // What allocate() took the slot from: nothing (a free slot), an evicted block of the
  // same class, or a chunk of another class, all of whose blocks were evicted.
  struct Allocation {
    uint32_t slot = kNoSlot;
    uint64_t offset = 0;          // where the slot's bytes start in the segment
    bool evicted = false;         // victims is not empty
    BlockKey victim;              // victims[0]
    uint64_t victim_lfu = 0;
    std::vector<Victim> victims;
    // Slot ids of a chunk that changed class, other than the victims and `slot`, whose
    // SlotInfo must say "no block" now (their offsets changed).
    std::vector<uint32_t> retired;
  };

  // `chunks` chunks of plan's chunk_bytes from `data_offset` in the segment.
  SlotTable(const SlotPlan& plan, uint32_t chunks, uint64_t data_offset, LfuParams params);
  // One class, one slot per chunk (tests).
  SlotTable(uint32_t slot_count, LfuParams params);

  // Slot ids (chunks * ids per chunk).
  uint32_t slot_count() const { return static_cast<uint32_t>(slots_.size()); }
  uint32_t chunk_count() const { return static_cast<uint32_t>(chunk_class_.size()); }
  const SlotPlan& plan() const { return plan_; }
  const Slot& slot(uint32_t i) const { return slots_[i]; }
  // The class of slot i's chunk (kNoClass while the chunk is unused) and the slot's bytes.
  static constexpr uint32_t kNoClass = 0xffffffffu;
  uint32_t class_of(uint32_t i) const { return chunk_class_[slots_[i].chunk]; }
  uint64_t offset(uint32_t i) const;

  // The slot holding or filling `key`, or kNoSlot.
  uint32_t find(const BlockKey& key) const { return index_.find(key); }

  // Takes a free slot of class `cls`, or a free chunk, or evicts the LFU victim among
  // ready, unpinned slots of every class whose rank is below `max_victim_rank` (prefetch
  // passes a bound so that it never evicts visited blocks, and never takes a chunk from
  // another class). The slot is kFilling for `key` with LFU word `lfu` and indexed. A
  // chunk taken from another class keeps its other slots until end_spills(slot).
  // REQUIRES: key not in the table. Returns nullopt when no slot can be had now.
  std::optional<Allocation> allocate(const BlockKey& key, uint32_t cls, uint64_t lfu, uint32_t now,
                                     uint32_t max_victim_rank = 0xffffffffu);
  std::optional<Allocation> allocate(const BlockKey& key, uint64_t lfu, uint32_t now,
                                     uint32_t max_victim_rank = 0xffffffffu) {
    return allocate(key, 0, lfu, now, max_victim_rank);
  }

  // The worker that fills `slot` is done (its spills written): a chunk that changed class
  // for it frees its other slots now (allocate: they overlap the victims' bytes).
  void end_spills(uint32_t slot);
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
    if (s.pins++ == 0) {
      ++pinned_;
      ++chunk_busy_[s.chunk];
    }
    ++s.stamp;
  }
  void unpin(uint32_t slot) {
    Slot& s = slots_[slot];
    if (--s.pins == 0) {
      --pinned_;
      --chunk_busy_[s.chunk];
    }
    ++s.stamp;
  }

  // In slots of the largest class (a free chunk counts as one chunk of it): with one class,
  // the slots.
  uint32_t free_slots() const;
  uint32_t ready_slots() const { return ready_; }
  uint32_t pinned_slots() const { return pinned_; }
  uint64_t evictions() const { return evictions_; }
  // Per class: its slots now (chunks x per chunk) and those filling or ready.
  uint32_t class_slots(uint32_t cls) const { return class_chunks_[cls] * plan_.per_chunk[cls]; }
  uint32_t class_used(uint32_t cls) const { return class_used_[cls]; }
  uint32_t class_free(uint32_t cls) const { return static_cast<uint32_t>(free_[cls].size()); }
  uint32_t class_chunks(uint32_t cls) const { return class_chunks_[cls]; }
  uint32_t free_chunks() const { return static_cast<uint32_t>(free_chunks_.size()); }

  // Calls fn(slot index, Slot) for each kReady slot (stats, tests).
  template <typename Fn>
  void for_each_ready(Fn&& fn) const {
    for (uint32_t i = 0; i < slots_.size(); ++i) {
      if (slots_[i].state == SlotState::kReady) fn(i, slots_[i]);
    }
  }

 private:
  struct Pick {
    uint32_t slot;
    bool other_class;
  };
  std::optional<Pick> pick_victim(uint32_t cls, uint32_t now, uint32_t max_rank);
  bool reclaimable(uint32_t chunk) const;
  void give_chunk(uint32_t chunk, uint32_t cls);
  void push_free(uint32_t slot);
  void remove_free(uint32_t slot);
  uint32_t take_free(uint32_t cls);
  void evict(uint32_t slot, Allocation* a);

  LfuParams params_;
  SlotPlan plan_;
  uint64_t data_offset_ = 0;
  uint32_t ids_per_chunk_ = 1;
  std::vector<Slot> slots_;
  std::vector<uint32_t> chunk_class_;   // kNoClass: unused
  std::vector<uint32_t> chunk_used_;    // slots filling or ready
  std::vector<uint32_t> chunk_busy_;    // slots pinned (a chunk with any is not reclaimed)
  std::vector<uint32_t> free_chunks_;   // LIFO, chunk 0 first
  std::vector<std::vector<uint32_t>> free_;  // per class, LIFO
  std::vector<uint32_t> class_chunks_, class_used_;
  std::vector<uint32_t> filling_in_chunk_;  // slots kFilling per chunk
  std::vector<uint8_t> chunk_spilling_;      // changed class; its other slots wait (end_spills)
  FlatIndex index_;
  EvictionPool pool_;
  std::vector<EvictionPool::Candidate> skipped_;
  uint64_t visit_clock_ = 0;
  uint32_t ready_ = 0, pinned_ = 0;
  uint64_t evictions_ = 0;
};

}  // namespace voltree::daemon
