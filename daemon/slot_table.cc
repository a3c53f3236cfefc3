#include "daemon/slot_table.h"

#include <cassert>

namespace voltree::daemon {

namespace {
// One scan of the table per this many evictions (at most 1024 candidates kept).
size_t pool_capacity(uint32_t slots) {
  return std::clamp<size_t>(slots / 32, 1, 1024);
}
}  // namespace

SlotTable::SlotTable(uint32_t slot_count, LfuParams params)
    : params_(params), slots_(slot_count), index_(slot_count), pool_(pool_capacity(slot_count)) {
  free_.reserve(slot_count);
  for (uint32_t i = slot_count; i-- > 0;) free_.push_back(i);  // slot 0 first
}

std::optional<uint32_t> SlotTable::pick_victim(uint32_t now, uint32_t max_rank) {
  auto valid = [this](const EvictionPool::Candidate& c) {
    const Slot& s = slots_[c.index];
    return s.stamp == c.stamp && s.state == SlotState::kReady && s.pins == 0;
  };
  for (int round = 0; round < 2; ++round) {
    if (auto c = pool_.pop(valid)) {
      if (lfu_rank(slots_[c->index].lfu, now) >= max_rank) {  // as of now, not the scan
        pool_.unpop(*c);
        return std::nullopt;
      }
      return c->index;
    }
    if (round == 0) {
      pool_.refill([this, now](auto&& emit) {
        for (uint32_t i = 0; i < slots_.size(); ++i) {
          const Slot& s = slots_[i];
          if (s.state != SlotState::kReady || s.pins != 0) continue;
          emit(EvictionPool::Candidate{lfu_rank(s.lfu, now), s.last_visit, i, s.stamp});
        }
      });
    }
  }
  return std::nullopt;
}

std::optional<SlotTable::Allocation> SlotTable::allocate(const BlockKey& key, uint64_t lfu,
                                                         uint32_t now, uint32_t max_victim_rank) {
  assert(index_.find(key) == kNoSlot);
  Allocation a;
  if (!free_.empty()) {
    a.slot = free_.back();
    free_.pop_back();
  } else {
    auto v = pick_victim(now, max_victim_rank);
    if (!v) return std::nullopt;
    a.slot = *v;
    Slot& s = slots_[a.slot];
    a.evicted = true;
    a.victim = s.key;
    a.victim_lfu = s.lfu;
    index_.erase(s.key);
    --ready_;
    ++evictions_;
  }
  Slot& s = slots_[a.slot];
  s.key = key;
  s.lfu = lfu;
  s.last_visit = ++visit_clock_;
  ++s.stamp;
  s.pins = 0;
  s.job = kNoJob;
  s.state = SlotState::kFilling;
  index_.insert(key, a.slot);
  return a;
}

void SlotTable::mark_ready(uint32_t slot) {
  Slot& s = slots_[slot];
  assert(s.state == SlotState::kFilling);
  s.state = SlotState::kReady;
  s.job = kNoJob;
  ++s.stamp;
  ++ready_;
}

void SlotTable::release(uint32_t slot) {
  Slot& s = slots_[slot];
  assert(s.pins == 0 && s.state != SlotState::kFree);
  if (s.state == SlotState::kReady) --ready_;
  index_.erase(s.key);
  s.state = SlotState::kFree;
  s.job = kNoJob;
  ++s.stamp;
  free_.push_back(slot);
}

}  // namespace voltree::daemon
