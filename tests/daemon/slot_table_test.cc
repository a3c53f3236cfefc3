// The RAM tier's slot table: states, pins, LFU victims.
#include "daemon/slot_table.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>
#include <set>
#include <unordered_map>

namespace voltree::daemon {
namespace {

BlockKey key(uint64_t n, uint32_t ds = 0) { return BlockKey{ds, NodeId(n)}; }

uint32_t fill(SlotTable& t, uint64_t n, uint32_t now = 0) {
  auto a = t.allocate(key(n), lfu_new(now), now);
  EXPECT_TRUE(a.has_value());
  t.mark_ready(a->slot);
  return a->slot;
}

TEST(SlotTable, FreeSlotsFirstThenIndexed) {
  SlotTable t(4, LfuParams{});
  std::set<uint32_t> slots;
  for (uint64_t n = 1; n <= 4; ++n) slots.insert(fill(t, n));
  EXPECT_EQ(slots.size(), 4u);
  EXPECT_EQ(t.free_slots(), 0u);
  EXPECT_EQ(t.ready_slots(), 4u);
  for (uint64_t n = 1; n <= 4; ++n) {
    uint32_t s = t.find(key(n));
    ASSERT_NE(s, kNoSlot);
    EXPECT_EQ(t.slot(s).key, key(n));
    EXPECT_EQ(t.slot(s).state, SlotState::kReady);
  }
  EXPECT_EQ(t.find(key(5)), kNoSlot);
  EXPECT_EQ(t.find(key(1, 1)), kNoSlot) << "keys include the dataset";
}

TEST(SlotTable, EvictsTheLeastVisitedAndReportsTheVictim) {
  SlotTable t(3, LfuParams{});
  uint32_t a = fill(t, 1), b = fill(t, 2), c = fill(t, 3);
  for (int i = 0; i < 5; ++i) t.visit(a, 0);
  t.visit(b, 0);
  for (int i = 0; i < 3; ++i) t.visit(c, 0);
  auto al = t.allocate(key(4), lfu_new(0), 0);
  ASSERT_TRUE(al);
  EXPECT_TRUE(al->evicted);
  EXPECT_EQ(al->slot, b);
  EXPECT_EQ(al->victim, key(2));
  EXPECT_EQ(t.find(key(2)), kNoSlot);
  EXPECT_EQ(t.find(key(4)), b);
  EXPECT_EQ(t.slot(b).state, SlotState::kFilling);
  EXPECT_EQ(t.evictions(), 1u);
}

TEST(SlotTable, PinnedAndFillingSlotsAreNeverVictims) {
  SlotTable t(3, LfuParams{});
  uint32_t a = fill(t, 1), b = fill(t, 2);
  auto c = t.allocate(key(3), lfu_new(0), 0);  // stays kFilling
  ASSERT_TRUE(c);
  for (int i = 0; i < 50; ++i) t.visit(b, 0);
  t.pin(a);  // a is the least visited but pinned
  auto d = t.allocate(key(4), lfu_new(0), 0);
  ASSERT_TRUE(d);
  EXPECT_EQ(d->slot, b);
  t.mark_ready(d->slot);
  t.pin(d->slot);
  EXPECT_FALSE(t.allocate(key(5), lfu_new(0), 0)) << "everything pinned or filling";
  t.unpin(a);
  auto e = t.allocate(key(5), lfu_new(0), 0);
  ASSERT_TRUE(e);
  EXPECT_EQ(e->slot, a);
  EXPECT_EQ(t.pinned_slots(), 1u);
}

TEST(SlotTable, MaxVictimRankProtectsVisitedBlocks) {
  SlotTable t(1, LfuParams{});
  uint32_t a = fill(t, 1);
  t.visit(a, 0);  // a block a viewer visited: rank >= kLfuInit << 16
  const uint32_t prefetch_bound = uint32_t{kLfuPrefetch} << 16;
  EXPECT_FALSE(t.allocate(key(2), lfu_new(0, kLfuPrefetch), 0, prefetch_bound));
  EXPECT_NE(t.find(key(1)), kNoSlot);
  // After it ages below the prefetch level (6 idle periods), prefetch may take it.
  EXPECT_TRUE(t.allocate(key(2), lfu_new(6, kLfuPrefetch), 6, prefetch_bound));
}

TEST(SlotTable, ReleaseFreesAndUnindexes) {
  SlotTable t(2, LfuParams{});
  auto a = t.allocate(key(1), lfu_new(0), 0);
  ASSERT_TRUE(a);
  t.release(a->slot);  // a rebuild that failed
  EXPECT_EQ(t.find(key(1)), kNoSlot);
  EXPECT_EQ(t.free_slots(), 2u);
  EXPECT_EQ(t.ready_slots(), 0u);
}

TEST(SlotTable, AgeingDemotesOldHotBlocks) {
  SlotTable t(2, LfuParams{});
  uint32_t old_hot = fill(t, 1, 0);
  for (int i = 0; i < 200; ++i) t.visit(old_hot, 0);
  uint32_t fresh = fill(t, 2, 100);
  t.visit(fresh, 100);
  // 100 periods later the old hot block decayed to 0; the fresh one was just visited.
  auto a = t.allocate(key(3), lfu_new(100), 100);
  ASSERT_TRUE(a);
  EXPECT_EQ(a->slot, old_hot);
}

}  // namespace
}  // namespace voltree::daemon

namespace voltree::daemon {
namespace {

// The flat index against std::unordered_map under random inserts and erases, with keys
// that collide on purpose (same node, other dataset; nearby nodes).
TEST(FlatIndex, AgreesWithAReferenceMap) {
  FlatIndex idx(1000);
  std::unordered_map<BlockKey, uint32_t, BlockKeyHash> ref;
  std::mt19937_64 rng(7);
  auto random_key = [&] {
    return BlockKey{static_cast<uint32_t>(rng() % 3), NodeId(rng() % 3000)};
  };
  for (int step = 0; step < 200000; ++step) {
    BlockKey k = random_key();
    auto it = ref.find(k);
    if (it == ref.end() && ref.size() < 1000 && rng() % 2) {
      uint32_t v = static_cast<uint32_t>(rng() % 100000);
      idx.insert(k, v);
      ref.emplace(k, v);
    } else if (it != ref.end() && rng() % 2) {
      idx.erase(k);
      ref.erase(it);
    }
    BlockKey q = random_key();
    auto r = ref.find(q);
    ASSERT_EQ(idx.find(q), r == ref.end() ? kNoSlot : r->second) << "step " << step;
  }
  for (const auto& [k, v] : ref) ASSERT_EQ(idx.find(k), v);
}

// Two classes in chunks of one size (u8 and f32 32^3 blocks: four u8 slots or one f32 a
// chunk). Chunks go to the class that needs one; the LFU victim is taken whatever its
// class, and a chunk that changes class gives up all its blocks (never a pinned one).
TEST(SlotTable, ClassesTakeChunksOnDemandAndTheLfuVictimWhateverItsClass) {
  const SlotPlan plan = SlotPlan::For({39304, 157216});
  ASSERT_EQ(plan.per_chunk, (std::vector<uint32_t>{4, 1}));
  SlotTable t(plan, 3, 4096, LfuParams{});
  EXPECT_EQ(t.slot_count(), 12u);
  EXPECT_EQ(t.free_slots(), 3u) << "in f32 slots";
  auto fill_in = [&t](uint64_t n, uint32_t cls, uint32_t now = 0) {
    auto a = t.allocate(key(n, cls), cls, lfu_new(now), now);
    EXPECT_TRUE(a.has_value());
    if (!a) return kNoSlot;
    t.mark_ready(a->slot);
    return a->slot;
  };
  // Five u8 blocks: two chunks (4 + 1), the f32 class one chunk.
  std::vector<uint32_t> u8;
  for (uint64_t n = 1; n <= 5; ++n) u8.push_back(fill_in(n, 0));
  const uint32_t f = fill_in(100, 1);
  EXPECT_EQ(t.class_chunks(0), 2u);
  EXPECT_EQ(t.class_chunks(1), 1u);
  EXPECT_EQ(t.class_slots(0), 8u);
  EXPECT_EQ(t.class_used(0), 5u);
  EXPECT_EQ(t.offset(u8[1]), 4096u + plan.strides[0]) << "slot 1 of chunk 0";
  EXPECT_EQ(t.offset(f), 4096u + 2 * plan.chunk_bytes) << "the third chunk";
  // Three more u8 blocks fill the free u8 slots; the ninth takes the LFU victim, which is
  // the f32 block (never visited; the u8 blocks are): its chunk becomes u8.
  for (uint64_t n = 6; n <= 8; ++n) fill_in(n, 0);
  for (uint64_t n = 1; n <= 8; ++n) t.visit(t.find(key(n, 0)), 0);
  auto a = t.allocate(key(9, 0), 0, lfu_new(0), 0);
  ASSERT_TRUE(a);
  ASSERT_EQ(a->victims.size(), 1u);
  EXPECT_EQ(a->victims[0].key, key(100, 1));
  EXPECT_EQ(a->victims[0].offset, 4096u + 2 * plan.chunk_bytes);
  EXPECT_EQ(a->slot / 4, 2u) << "in the f32 block's chunk";
  EXPECT_EQ(a->retired.size(), 3u) << "the chunk's other ids: no block at new offsets";
  EXPECT_EQ(t.class_chunks(1), 0u);
  EXPECT_EQ(t.class_slots(0), 12u);
  t.mark_ready(a->slot);
  EXPECT_EQ(t.class_free(0), 0u) << "the chunk's other slots overlap the victim's bytes";
  t.end_spills(a->slot);  // its worker spilled them
  EXPECT_EQ(t.class_free(0), 3u);
  // An f32 block now: the victim is a u8 block (all visited once; the least recent is
  // block 1), and its whole chunk goes, unless one of them is pinned.
  t.pin(t.find(key(2, 0)));
  t.visit(t.find(key(9, 0)), 0);
  auto b = t.allocate(key(101, 1), 1, lfu_new(0), 0);
  ASSERT_TRUE(b);
  EXPECT_EQ(b->victims.size(), 4u);
  for (const auto& v : b->victims) EXPECT_NE(v.key, key(2, 0)) << "a pinned block stays";
  EXPECT_EQ(t.find(key(2, 0)) / 4, 0u) << "its chunk was not taken";
  EXPECT_EQ(t.class_used(0), 5u);
  EXPECT_EQ(t.class_used(1), 1u);
  // Prefetch (a rank bound) never empties a chunk of another class: here only u8 blocks
  // could go (the f32 one is still filling).
  EXPECT_FALSE(t.allocate(key(102, 1), 1, lfu_new(0, kLfuPrefetch), 0, 0xfffffffeu));
  t.mark_ready(b->slot);
  for (uint64_t n = 50; n < 53; ++n) fill_in(n, 0);
  EXPECT_EQ(t.class_used(0), 8u);
  // A chunk whose blocks are all released goes back to every class.
  t.release(b->slot);
  EXPECT_EQ(t.free_chunks(), 1u);
  EXPECT_EQ(t.class_chunks(1), 0u);
}

// Random operations on two classes (the daemon's: u8 and i16 blocks of one store, two to a
// chunk and one), checked after each against the table's own slots: allocate succeeds
// exactly when a free slot of the class, a free chunk, an unpinned ready block of the class
// or a chunk of the other class with nothing pinned or filling exists; a chunk that changed
// class keeps its other slots until end_spills.
TEST(SlotTable, RandomOperationsOnTwoClassesAllocateExactlyWhenASlotCanBeHad) {
  const SlotPlan plan = SlotPlan::For({39304, 78608});
  ASSERT_EQ(plan.per_chunk, (std::vector<uint32_t>{2, 1}));
  constexpr uint32_t kChunks = 12;
  SlotTable t(plan, kChunks, 4096, LfuParams{});
  const uint32_t ids = plan.ids_per_chunk();
  std::mt19937 rng(17);
  uint64_t allocated = 0, refused = 0, changed_class = 0;
  std::vector<uint32_t> filling;           // slots being filled
  std::set<uint32_t> spilling;             // of those, slots whose chunk changed class
  std::set<uint32_t> withheld;             // slots that wait for a spilling slot's end_spills
  std::vector<uint32_t> pinned;            // one entry per pin
  uint64_t next_key = 1;
  uint32_t now = 0;
  auto slots_of = [&](uint32_t chunk, auto&& fn) {
    for (uint32_t j = 0; j < ids; ++j) fn(chunk * ids + j, j);
  };
  auto can_allocate = [&](uint32_t cls) {
    for (uint32_t c = 0; c < kChunks; ++c) {
      const uint32_t k = t.class_of(c * ids);
      uint32_t busy = 0, ready = 0, used = 0;
      bool free_slot = false;
      slots_of(c, [&](uint32_t i, uint32_t j) {
        if (k == SlotTable::kNoClass || j >= plan.per_chunk[k]) return;
        const auto& s = t.slot(i);
        if (s.state != SlotState::kFree) ++used;
        if (s.pins > 0 || s.state == SlotState::kFilling) ++busy;
        if (s.state == SlotState::kReady) ++ready;
        if (s.state == SlotState::kReady && s.pins == 0 && k == cls) free_slot = true;
        if (s.state == SlotState::kFree && k == cls && !withheld.count(i)) free_slot = true;
      });
      if (k == SlotTable::kNoClass || free_slot) return true;
      if (k != cls && busy == 0 && ready > 0) return true;
      EXPECT_TRUE(k == SlotTable::kNoClass || used > 0 || spilling.size() > 0)
          << "chunk " << c << " of class " << k << " holds nothing and was not given back";
    }
    return false;
  };
  auto take = [&](std::vector<uint32_t>& v, size_t at) {
    const uint32_t x = v[at];
    v[at] = v.back();
    v.pop_back();
    return x;
  };
  auto finish = [&](uint32_t slot) {
    if (spilling.erase(slot)) {
      const uint32_t c = slot / ids;
      slots_of(c, [&](uint32_t i, uint32_t) { withheld.erase(i); });
    }
  };
  for (int step = 0; step < 200000; ++step) {
    const uint32_t op = rng() % 100;
    if (op < 30) {  // allocate
      const uint32_t cls = rng() % 2;
      const bool expect = can_allocate(cls);
      const BlockKey k{cls, NodeId(next_key++)};
      auto a = t.allocate(k, cls, lfu_new(now), now);
      ASSERT_EQ(a.has_value(), expect) << "step " << step << " class " << cls;
      if (!a) {
        ++refused;
        continue;
      }
      ++allocated;
      ASSERT_EQ(t.slot(a->slot).state, SlotState::kFilling);
      ASSERT_EQ(t.class_of(a->slot), cls);
      ASSERT_FALSE(withheld.count(a->slot)) << "step " << step;
      filling.push_back(a->slot);
      const bool changed = !a->victims.empty() &&
                           std::any_of(a->victims.begin(), a->victims.end(), [&](const auto& v) {
                             return v.key.dataset != cls;
                           });
      changed_class += changed;
      if (changed && plan.per_chunk[cls] > 1) {
        spilling.insert(a->slot);
        slots_of(a->slot / ids, [&](uint32_t i, uint32_t j) {
          if (i != a->slot && j < plan.per_chunk[cls]) withheld.insert(i);
        });
      }
    } else if (op < 55 && !filling.empty()) {  // a worker is done
      const uint32_t slot = take(filling, rng() % filling.size());
      t.end_spills(slot);
      finish(slot);
      if (rng() % 10 == 0) {
        t.release(slot);  // the rebuild failed
      } else {
        t.mark_ready(slot);
        if (rng() % 2) {  // a waiter pins it
          t.pin(slot);
          pinned.push_back(slot);
        }
      }
    } else if (op < 75 && !pinned.empty()) {
      t.unpin(take(pinned, rng() % pinned.size()));
    } else if (op < 90) {  // a visit or a pin of a resident block
      const uint32_t i = rng() % t.slot_count();
      if (t.slot(i).state != SlotState::kReady) continue;
      t.visit(i, now);
      if (rng() % 3 == 0) {
        t.pin(i);
        pinned.push_back(i);
      }
    } else if (op < 92) {  // a dataset goes away: one unpinned resident block freed
      const uint32_t i = rng() % t.slot_count();
      if (t.slot(i).state != SlotState::kReady || t.slot(i).pins != 0) continue;
      t.release(i);
    } else if (op < 93) {
      ++now;
    }
  }
  // Every path was taken many times (about 49k, 11k and 12k).
  EXPECT_GT(allocated, 10000u);
  EXPECT_GT(refused, 1000u);
  EXPECT_GT(changed_class, 1000u);
}

}  // namespace
}  // namespace voltree::daemon
