// The eviction policy of both tiers: least frequently visited, with ageing.
//
// Why this policy. A viewer's cut changes a little from one view to the next: the coarse
// blocks near the root and the blocks of the region being studied come back again and
// again, while a fly-through touches each far block once. Pure LRU lets one fly-through
// flush the hot set; pure LFU keeps yesterday's hot set forever. So, as in Redis
// (src/evict.c), every block carries a small logarithmic visit counter that also decays
// with time: frequency decides, and a block nobody visits loses one counter step per
// decay period (default one minute), so a hot set from a finished session drains out in a
// few hours at most (255 periods), and a cold block needs only a few visits to climb back.
//
// A visit is the block being part of an acquired cut (docs/DESIGN.md): once per acquire.
//
// The counter is logarithmic in the sense Redis uses: going from counter c to c+1 takes
// (c - kLfuInit) * log_factor + 1 visits, so after v visits c ~ kLfuInit + sqrt(2v/f), and
// 8 bits reach from one visit to ~300k (f = 10). Redis takes each step with probability
// 1/((c - init) f + 1); we count the visits toward the next step instead ("credit"), which
// has the same expected behaviour but is deterministic, and lets (counter, credit) order
// blocks exactly by visits when no time has passed.
//
// New blocks start at kLfuInit, not 0, so that a block just rebuilt is not the very next
// victim (Redis: LFU_INIT_VAL); prefetched blocks start one below, so that they never
// push out a block some viewer actually visited.
//
// The word, one per slot (RAM and disk tier alike; stored in the disk tier's slot headers):
//
//   63                               32 31         24 23             8 7        0
//   +-----------------------------------+-------------+----------------+----------+
//   | ldt: decay period of last update  | counter (8) | credit (16)    | zero (8) |
//   +-----------------------------------+-------------+----------------+----------+
//
//   ldt:     "now" (unix seconds / decay period) when the word was last decayed; elapsed
//            periods since then are taken off the counter on the next look.
//   counter: logarithmic visit frequency, saturating at 255.
//   credit:  visits since the counter last stepped up (< the next step's cost).
//
// Eviction takes the block with the lowest rank (decayed counter, then credit), the least
// recently visited among equals. Everything below is pure and small; the slot table and
// the disk tier call it, and tests/daemon/lfu_test.cc replays traces through it.
#pragma once

#include <algorithm>
#include <cstdint>
#include <optional>
#include <vector>

namespace voltree::daemon {

inline constexpr uint8_t kLfuInit = 5;
inline constexpr uint8_t kLfuPrefetch = kLfuInit - 1;
inline constexpr uint32_t kLfuDefaultLogFactor = 10;
inline constexpr uint32_t kLfuMaxLogFactor = 256;  // a step must fit the 16-bit credit

struct LfuParams {
  uint32_t log_factor = kLfuDefaultLogFactor;  // 1..kLfuMaxLogFactor
};

inline uint64_t lfu_pack(uint32_t ldt, uint8_t counter, uint16_t credit) {
  return (uint64_t{ldt} << 32) | (uint64_t{counter} << 24) | (uint64_t{credit} << 8);
}
inline uint32_t lfu_ldt(uint64_t w) { return static_cast<uint32_t>(w >> 32); }
inline uint8_t lfu_counter(uint64_t w) { return static_cast<uint8_t>(w >> 24); }
inline uint16_t lfu_credit(uint64_t w) { return static_cast<uint16_t>(w >> 8); }

// Visits needed to step the counter up from c.
inline uint32_t lfu_step(uint8_t c, const LfuParams& p) {
  return c <= kLfuInit ? 1u : (c - kLfuInit) * p.log_factor + 1u;
}

// The word as of `now` (in decay periods): one counter step off per elapsed period; the
// partial credit goes with the first step. A clock that went backwards decays nothing.
inline uint64_t lfu_decay(uint64_t w, uint32_t now) {
  uint32_t ldt = lfu_ldt(w);
  if (now <= ldt) return w;
  uint32_t periods = now - ldt;
  uint8_t c = lfu_counter(w);
  uint8_t nc = periods >= c ? 0 : static_cast<uint8_t>(c - periods);
  return lfu_pack(now, nc, 0);
}

// A new block's word.
inline uint64_t lfu_new(uint32_t now, uint8_t counter = kLfuInit) {
  return lfu_pack(now, counter, 0);
}

// One visit at `now`.
inline uint64_t lfu_visit(uint64_t w, uint32_t now, const LfuParams& p) {
  w = lfu_decay(w, now);
  uint8_t c = lfu_counter(w);
  if (c == 255) return lfu_pack(std::max(now, lfu_ldt(w)), c, 0);
  uint32_t credit = lfu_credit(w) + 1u;
  if (credit >= lfu_step(c, p)) return lfu_pack(std::max(now, lfu_ldt(w)), c + 1, 0);
  return lfu_pack(std::max(now, lfu_ldt(w)), c, static_cast<uint16_t>(credit));
}

// Eviction rank as of `now`: lower goes first.
inline uint32_t lfu_rank(uint64_t w, uint32_t now) {
  uint64_t d = lfu_decay(w, now);
  return (uint32_t{lfu_counter(d)} << 16) | lfu_credit(d);
}

// The candidates of one scan, lowest rank first, so that evicting K blocks costs one scan
// of the table per `capacity` evictions instead of one per eviction. A candidate is taken
// only if its entry is unchanged since the scan (same stamp: no visit, pin or refill since)
// and still evictable, so the pool never evicts what it should not; what it may miss is a
// block that became evictable after the scan, which the next scan sees.
class EvictionPool {
 public:
  struct Candidate {
    uint32_t rank;
    uint64_t last_visit;  // tie-break: least recently visited first
    uint32_t index;       // slot
    uint64_t stamp;       // the entry's stamp at the scan
  };

  explicit EvictionPool(size_t capacity) : capacity_(std::max<size_t>(capacity, 1)) {}

  size_t capacity() const { return capacity_; }
  size_t size() const { return pool_.size(); }

  // Refills from a scan: for_each(emit) calls emit(Candidate) for every evictable entry.
  template <typename ForEach>
  void refill(ForEach&& for_each) {
    scratch_.clear();
    for_each([this](const Candidate& c) { scratch_.push_back(c); });
    auto better = [](const Candidate& a, const Candidate& b) {
      return a.rank != b.rank ? a.rank < b.rank : a.last_visit < b.last_visit;
    };
    size_t keep = std::min(capacity_, scratch_.size());
    std::partial_sort(scratch_.begin(), scratch_.begin() + keep, scratch_.end(), better);
    pool_.assign(scratch_.rbegin() + (scratch_.size() - keep), scratch_.rend());
  }

  // Takes the best remaining candidate with valid(c), or nullopt when the pool is used up.
  template <typename Valid>
  std::optional<Candidate> pop(Valid&& valid) {
    while (!pool_.empty()) {
      Candidate c = pool_.back();
      pool_.pop_back();
      if (valid(c)) return c;
    }
    return std::nullopt;
  }
  // Puts back the candidate pop() just returned (the caller did not take it after all).
  void unpop(const Candidate& c) { pool_.push_back(c); }

  void clear() { pool_.clear(); }

 private:
  size_t capacity_;
  std::vector<Candidate> pool_;     // worst first, best at the back
  std::vector<Candidate> scratch_;  // reused by refill
};

}  // namespace voltree::daemon
