#include "daemon/slot_table.h"

#include <algorithm>
#include <cassert>

namespace voltree::daemon {

namespace {
// One scan of the table per this many evictions (at most 1024 candidates kept).
size_t pool_capacity(uint32_t slots) {
  return std::clamp<size_t>(slots / 32, 1, 1024);
}
}  // namespace

SlotTable::SlotTable(const SlotPlan& plan, uint32_t chunks, uint64_t data_offset,
                     LfuParams params)
    : params_(params),
      plan_(plan),
      data_offset_(data_offset),
      ids_per_chunk_(std::max<uint32_t>(plan.ids_per_chunk(), 1)),
      slots_(size_t{chunks} * ids_per_chunk_),
      chunk_class_(chunks, kNoClass),
      chunk_used_(chunks, 0),
      chunk_busy_(chunks, 0),
      free_(plan.classes()),
      class_chunks_(plan.classes(), 0),
      class_used_(plan.classes(), 0),
      filling_in_chunk_(chunks, 0),
      chunk_spilling_(chunks, 0),
      index_(chunks * ids_per_chunk_),
      pool_(pool_capacity(chunks * ids_per_chunk_)) {
  free_chunks_.reserve(chunks);
  for (uint32_t c = chunks; c-- > 0;) free_chunks_.push_back(c);  // chunk 0 first
  for (uint32_t i = 0; i < slots_.size(); ++i) slots_[i].chunk = i / ids_per_chunk_;
}

SlotTable::SlotTable(uint32_t slot_count, LfuParams params)
    : SlotTable(SlotPlan::For({client::wire::kSlotAlignment}), slot_count, 0, params) {}

uint64_t SlotTable::offset(uint32_t i) const {
  const uint32_t chunk = i / ids_per_chunk_, cls = chunk_class_[chunk];
  const uint64_t base = data_offset_ + uint64_t{chunk} * plan_.chunk_bytes;
  const uint32_t j = i % ids_per_chunk_;
  // An id past its chunk's class holds nothing; it points at the chunk.
  return cls == kNoClass || j >= plan_.per_chunk[cls] ? base : base + uint64_t{j} * plan_.strides[cls];
}

uint32_t SlotTable::free_slots() const {
  const uint32_t largest = plan_.classes() - 1;
  uint64_t bytes = uint64_t{free_chunks()} * plan_.chunk_bytes;
  for (uint32_t k = 0; k < plan_.classes(); ++k) bytes += free_[k].size() * plan_.cost(k);
  return static_cast<uint32_t>(bytes / plan_.cost(largest));
}

void SlotTable::push_free(uint32_t slot) {
  auto& f = free_[class_of(slot)];
  slots_[slot].free_pos = static_cast<uint32_t>(f.size());
  f.push_back(slot);
}

void SlotTable::remove_free(uint32_t slot) {
  auto& f = free_[class_of(slot)];
  const uint32_t pos = slots_[slot].free_pos;
  assert(pos < f.size() && f[pos] == slot);
  f[pos] = f.back();
  slots_[f[pos]].free_pos = pos;
  f.pop_back();
  slots_[slot].free_pos = kNoSlot;
}

uint32_t SlotTable::take_free(uint32_t cls) {
  auto& f = free_[cls];
  if (f.empty()) return kNoSlot;
  const uint32_t slot = f.back();
  f.pop_back();
  slots_[slot].free_pos = kNoSlot;
  return slot;
}

void SlotTable::give_chunk(uint32_t chunk, uint32_t cls) {
  chunk_class_[chunk] = cls;
  ++class_chunks_[cls];
  for (uint32_t j = plan_.per_chunk[cls]; j-- > 0;) push_free(chunk * ids_per_chunk_ + j);  // j = 0 first
}

bool SlotTable::reclaimable(uint32_t chunk) const {
  return chunk_busy_[chunk] == 0 && filling_in_chunk_[chunk] == 0;
}

void SlotTable::evict(uint32_t slot, Allocation* a) {
  Slot& s = slots_[slot];
  a->victims.push_back(Victim{s.key, s.lfu, slot, offset(slot)});
  index_.erase(s.key);
  s.state = SlotState::kFree;
  ++s.stamp;
  --ready_;
  ++evictions_;
  --chunk_used_[slot / ids_per_chunk_];
  --class_used_[class_of(slot)];
}

std::optional<SlotTable::Pick> SlotTable::pick_victim(uint32_t cls, uint32_t now,
                                                      uint32_t max_rank) {
  auto valid = [this](const EvictionPool::Candidate& c) {
    const Slot& s = slots_[c.index];
    return s.stamp == c.stamp && s.state == SlotState::kReady && s.pins == 0;
  };
  // Prefetch (a rank bound) only takes blocks of its own class: it never empties a chunk.
  const bool own_class_only = max_rank != 0xffffffffu;
  std::optional<Pick> pick;
  skipped_.clear();
  for (int round = 0; round < 2 && !pick; ++round) {
    bool bound = false;
    while (auto c = pool_.pop(valid)) {
      if (lfu_rank(slots_[c->index].lfu, now) >= max_rank) {  // as of now, not the scan
        pool_.unpop(*c);
        bound = true;
        break;
      }
      const uint32_t k = class_of(c->index);
      if (k == cls) {
        pick = Pick{c->index, false};
        break;
      }
      if (!own_class_only && reclaimable(c->index / ids_per_chunk_)) {
        pick = Pick{c->index, true};
        break;
      }
      skipped_.push_back(*c);  // a candidate for its own class later
    }
    if (pick || bound) break;
    if (round == 0) {
      skipped_.clear();  // the scan finds them again
      pool_.refill([this, now](auto&& emit) {
        for (uint32_t i = 0; i < slots_.size(); ++i) {
          const Slot& s = slots_[i];
          if (s.state != SlotState::kReady || s.pins != 0) continue;
          emit(EvictionPool::Candidate{lfu_rank(s.lfu, now), s.last_visit, i, s.stamp});
        }
      });
    }
  }
  for (auto it = skipped_.rbegin(); it != skipped_.rend(); ++it) pool_.unpop(*it);
  const bool skipped_some = !skipped_.empty();
  skipped_.clear();
  if (pick || !skipped_some) return pick;
  // The pool's candidates (the lowest ranks of the last scan) are all in chunks of other
  // classes that cannot be taken now (a pinned or filling neighbour): the best block that
  // can go, by one scan of the table, so that a class is never kept waiting by a pool that
  // is full of unusable candidates while a usable one exists.
  std::optional<EvictionPool::Candidate> best;
  for (uint32_t i = 0; i < slots_.size(); ++i) {
    const Slot& s = slots_[i];
    if (s.state != SlotState::kReady || s.pins != 0) continue;
    if (class_of(i) != cls && (own_class_only || !reclaimable(i / ids_per_chunk_))) continue;
    const EvictionPool::Candidate c{lfu_rank(s.lfu, now), s.last_visit, i, s.stamp};
    if (c.rank >= max_rank) continue;
    if (!best || c.rank < best->rank || (c.rank == best->rank && c.last_visit < best->last_visit)) {
      best = c;
    }
  }
  if (best) pick = Pick{best->index, class_of(best->index) != cls};
  return pick;
}

std::optional<SlotTable::Allocation> SlotTable::allocate(const BlockKey& key, uint32_t cls,
                                                         uint64_t lfu, uint32_t now,
                                                         uint32_t max_victim_rank) {
  assert(index_.find(key) == kNoSlot);
  assert(cls < plan_.classes());
  Allocation a;
  uint32_t slot = take_free(cls);
  if (slot == kNoSlot && !free_chunks_.empty()) {
    const uint32_t chunk = free_chunks_.back();
    free_chunks_.pop_back();
    give_chunk(chunk, cls);
    slot = take_free(cls);
  }
  if (slot == kNoSlot) {
    auto v = pick_victim(cls, now, max_victim_rank);
    if (!v) return std::nullopt;
    if (!v->other_class) {
      evict(v->slot, &a);
      slot = v->slot;
    } else {
      // The victim's chunk changes class: every block in it goes (none is pinned or
      // filling: reclaimable), and its bytes become slots of `cls`.
      const uint32_t chunk = v->slot / ids_per_chunk_, old = chunk_class_[chunk];
      const uint32_t first = chunk * ids_per_chunk_;
      for (uint32_t j = 0; j < plan_.per_chunk[old]; ++j) {
        const uint32_t id = first + j;
        if (slots_[id].state == SlotState::kReady) {
          evict(id, &a);
        } else {
          remove_free(id);
        }
      }
      assert(chunk_used_[chunk] == 0);
      --class_chunks_[old];
      // The victims' bytes are spilled by the worker of this allocation before it writes
      // its block; the chunk's other new slots overlap them, so they are free only once
      // that worker is done (end_spills).
      chunk_class_[chunk] = cls;
      ++class_chunks_[cls];
      slot = first;
      chunk_spilling_[chunk] = plan_.per_chunk[cls] > 1;
      const uint32_t span = std::max(plan_.per_chunk[old], plan_.per_chunk[cls]);
      for (uint32_t j = 0; j < span; ++j) {
        const uint32_t id = first + j;
        const bool victim = std::any_of(a.victims.begin(), a.victims.end(),
                                        [id](const Victim& x) { return x.slot == id; });
        if (id != slot && !victim) a.retired.push_back(id);
      }
    }
    a.evicted = true;
    a.victim = a.victims.front().key;
    a.victim_lfu = a.victims.front().lfu;
  }
  Slot& s = slots_[slot];
  s.key = key;
  s.lfu = lfu;
  s.last_visit = ++visit_clock_;
  ++s.stamp;
  s.pins = 0;
  s.job = kNoJob;
  s.state = SlotState::kFilling;
  index_.insert(key, slot);
  const uint32_t chunk = slot / ids_per_chunk_;
  ++chunk_used_[chunk];
  ++filling_in_chunk_[chunk];
  ++class_used_[cls];
  a.slot = slot;
  a.offset = offset(slot);
  return a;
}

void SlotTable::end_spills(uint32_t slot) {
  const uint32_t chunk = slot / ids_per_chunk_;
  if (!chunk_spilling_[chunk]) return;
  chunk_spilling_[chunk] = 0;
  const uint32_t first = chunk * ids_per_chunk_;
  for (uint32_t j = plan_.per_chunk[chunk_class_[chunk]]; j-- > 0;) {
    if (first + j != slot) push_free(first + j);
  }
}

void SlotTable::mark_ready(uint32_t slot) {
  Slot& s = slots_[slot];
  assert(s.state == SlotState::kFilling);
  s.state = SlotState::kReady;
  s.job = kNoJob;
  ++s.stamp;
  ++ready_;
  --filling_in_chunk_[slot / ids_per_chunk_];
}

void SlotTable::release(uint32_t slot) {
  Slot& s = slots_[slot];
  assert(s.pins == 0 && s.state != SlotState::kFree);
  end_spills(slot);
  const uint32_t chunk = slot / ids_per_chunk_, cls = chunk_class_[chunk];
  if (s.state == SlotState::kReady) --ready_;
  if (s.state == SlotState::kFilling) --filling_in_chunk_[chunk];
  index_.erase(s.key);
  s.state = SlotState::kFree;
  s.job = kNoJob;
  ++s.stamp;
  --class_used_[cls];
  push_free(slot);
  if (--chunk_used_[chunk] == 0) {  // an empty chunk goes back to every class
    for (uint32_t j = 0; j < plan_.per_chunk[cls]; ++j) remove_free(chunk * ids_per_chunk_ + j);
    --class_chunks_[cls];
    chunk_class_[chunk] = kNoClass;
    free_chunks_.push_back(chunk);
  }
}

}  // namespace voltree::daemon
