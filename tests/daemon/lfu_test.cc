// The LFU policy (daemon/lfu.h): its pure functions, the eviction pool, and trace replays
// through the real SlotTable against an LRU baseline — the simulator that tunes the policy.
#include "daemon/lfu.h"

#include <gtest/gtest.h>

#include <list>
#include <random>
#include <unordered_map>

#include "daemon/slot_table.h"

namespace voltree::daemon {
namespace {

const LfuParams kP{};  // log factor 10

TEST(Lfu, PackRoundTrip) {
  uint64_t w = lfu_pack(0xabcdef12u, 200, 0xbeef);
  EXPECT_EQ(lfu_ldt(w), 0xabcdef12u);
  EXPECT_EQ(lfu_counter(w), 200);
  EXPECT_EQ(lfu_credit(w), 0xbeef);
  EXPECT_EQ(w & 0xff, 0u) << "the low byte is reserved";
}

TEST(Lfu, StepsGrowLinearlySoTheCounterIsLogarithmic) {
  EXPECT_EQ(lfu_step(0, kP), 1u);
  EXPECT_EQ(lfu_step(kLfuInit, kP), 1u);
  EXPECT_EQ(lfu_step(kLfuInit + 1, kP), 11u);
  EXPECT_EQ(lfu_step(255, kP), 2501u);
  EXPECT_LT(lfu_step(255, LfuParams{kLfuMaxLogFactor}), 65536u) << "fits the credit";
  // v visits give about kLfuInit + sqrt(2v/f).
  for (uint32_t v : {10u, 100u, 1000u, 10000u}) {
    uint64_t w = lfu_new(0);
    for (uint32_t i = 0; i < v; ++i) w = lfu_visit(w, 0, kP);
    double expect = kLfuInit + std::sqrt(2.0 * v / kP.log_factor);
    EXPECT_NEAR(lfu_counter(w), expect, 1.5) << v << " visits";
  }
}

TEST(Lfu, MoreVisitsRankStrictlyHigherWithoutTime) {
  uint64_t w = lfu_new(7);
  uint32_t last = lfu_rank(w, 7);
  for (int i = 0; i < 5000; ++i) {
    w = lfu_visit(w, 7, kP);
    uint32_t r = lfu_rank(w, 7);
    ASSERT_GT(r, last) << "visit " << i;
    last = r;
  }
}

TEST(Lfu, SaturatesAt255) {
  uint64_t w = lfu_pack(0, 254, 0);
  for (int i = 0; i < 100000; ++i) w = lfu_visit(w, 0, LfuParams{1});
  EXPECT_EQ(lfu_counter(w), 255);
  EXPECT_EQ(lfu_counter(lfu_visit(w, 0, kP)), 255);
}

TEST(Lfu, DecayTakesOneStepPerPeriodAndDropsCredit) {
  uint64_t w = lfu_pack(100, 20, 7);
  EXPECT_EQ(lfu_decay(w, 100), w) << "no time, no decay";
  EXPECT_EQ(lfu_decay(w, 99), w) << "a clock that went back decays nothing";
  uint64_t d = lfu_decay(w, 103);
  EXPECT_EQ(lfu_counter(d), 17);
  EXPECT_EQ(lfu_credit(d), 0);
  EXPECT_EQ(lfu_ldt(d), 103u);
  EXPECT_EQ(lfu_counter(lfu_decay(w, 100 + 1000)), 0) << "floor at 0";
  // Yesterday's hottest block (255) is cold after 255 idle periods (4h15 at 1 min).
  EXPECT_EQ(lfu_counter(lfu_decay(lfu_pack(0, 255, 0), 255)), 0);
  // Decay applies before the visit counts.
  uint64_t v = lfu_visit(lfu_pack(10, 12, 0), 14, kP);
  EXPECT_EQ(lfu_counter(v), 8);
  EXPECT_EQ(lfu_credit(v), 1);
  EXPECT_EQ(lfu_ldt(v), 14u);
}

TEST(Lfu, NewAndPrefetchedBlocksStartLow) {
  uint64_t fresh = lfu_visit(lfu_new(0), 0, kP);  // rebuilt for a cut: one visit
  uint64_t pre = lfu_new(0, kLfuPrefetch);
  EXPECT_LT(lfu_rank(pre, 0), lfu_rank(fresh, 0));
  EXPECT_LT(lfu_rank(pre, 0), uint32_t{kLfuInit} << 16);
  EXPECT_GE(lfu_rank(pre, 0), uint32_t{kLfuPrefetch} << 16)
      << "prefetch may evict only what ranks below kLfuPrefetch<<16: not other prefetches";
}

TEST(EvictionPool, KeepsTheLowestAndSkipsStaleCandidates) {
  EvictionPool pool(3);
  std::vector<uint32_t> ranks = {50, 10, 40, 20, 30};
  std::vector<uint64_t> stamps(ranks.size(), 1);
  pool.refill([&](auto&& emit) {
    for (uint32_t i = 0; i < ranks.size(); ++i) emit({ranks[i], i, i, stamps[i]});
  });
  EXPECT_EQ(pool.size(), 3u);
  auto valid = [&](const EvictionPool::Candidate& c) { return stamps[c.index] == c.stamp; };
  stamps[3] = 2;  // rank 20 was visited after the scan
  auto a = pool.pop(valid);
  ASSERT_TRUE(a);
  EXPECT_EQ(a->index, 1u);  // rank 10
  pool.unpop(*a);
  EXPECT_EQ(pool.pop(valid)->index, 1u);
  EXPECT_EQ(pool.pop(valid)->index, 4u) << "rank 20 is stale: next is 30";
  EXPECT_FALSE(pool.pop(valid)) << "the pool held 3";
}

TEST(EvictionPool, TiesGoToTheLeastRecentlyVisited) {
  EvictionPool pool(8);
  pool.refill([&](auto&& emit) {
    emit({5, 30, 0, 0});
    emit({5, 10, 1, 0});
    emit({5, 20, 2, 0});
  });
  auto all = [](const EvictionPool::Candidate&) { return true; };
  EXPECT_EQ(pool.pop(all)->index, 1u);
  EXPECT_EQ(pool.pop(all)->index, 2u);
  EXPECT_EQ(pool.pop(all)->index, 0u);
}

// ---- trace replay ------------------------------------------------------------------

struct Access {
  uint32_t period;  // the clock, in decay periods
  uint32_t block;
};

// Replays a trace through the daemon's SlotTable (allocate on miss, visit on every access)
// and returns the hit rate over the accesses i >= from for which counts(block) holds.
using Counts = bool (*)(uint32_t block);
bool all_blocks(uint32_t) { return true; }
bool hot_blocks(uint32_t b) { return b < 1000; }

double replay_lfu(const std::vector<Access>& trace, uint32_t capacity, size_t from,
                  bool ageing, Counts counts = all_blocks) {
  SlotTable t(capacity, kP);
  size_t hits = 0, counted = 0;
  for (size_t i = 0; i < trace.size(); ++i) {
    const uint32_t now = ageing ? trace[i].period : 0;
    BlockKey k{0, NodeId(trace[i].block)};
    uint32_t s = t.find(k);
    bool hit = s != kNoSlot;
    if (!hit) {
      auto a = t.allocate(k, lfu_new(now), now);
      EXPECT_TRUE(a.has_value());
      s = a->slot;
      t.mark_ready(s);
    }
    t.visit(s, now);
    if (i >= from && counts(trace[i].block)) {
      ++counted;
      hits += hit;
    }
  }
  return counted ? static_cast<double>(hits) / counted : 0;
}

double replay_lru(const std::vector<Access>& trace, uint32_t capacity, size_t from,
                  Counts counts = all_blocks) {
  std::list<uint32_t> order;
  std::unordered_map<uint32_t, std::list<uint32_t>::iterator> where;
  size_t hits = 0, counted = 0;
  for (size_t i = 0; i < trace.size(); ++i) {
    uint32_t b = trace[i].block;
    auto it = where.find(b);
    bool hit = it != where.end();
    if (hit) {
      order.erase(it->second);
    } else if (order.size() == capacity) {
      where.erase(order.back());
      order.pop_back();
    }
    order.push_front(b);
    where[b] = order.begin();
    if (i >= from && counts(trace[i].block)) {
      ++counted;
      hits += hit;
    }
  }
  return counted ? static_cast<double>(hits) / counted : 0;
}

// A viewer's hot region visited again and again, with fly-throughs that touch many far
// blocks once: LRU lets every fly-through flush the hot set; LFU keeps it.
TEST(LfuTrace, HotSetSurvivesScans) {
  std::mt19937 rng(1);
  std::vector<Access> trace;
  uint32_t next_cold = 1000;
  for (int round = 0; round < 40; ++round) {
    for (int i = 0; i < 200; ++i) trace.push_back({0, static_cast<uint32_t>(rng() % 100)});   // hot: 100 blocks
    for (int i = 0; i < 300; ++i) trace.push_back({0, next_cold++});   // a fly-through
  }
  const size_t warm = trace.size() / 4;
  double lfu = replay_lfu(trace, 150, warm, true, hot_blocks);
  double lru = replay_lru(trace, 150, warm, hot_blocks);
  EXPECT_GT(lfu, 0.95) << "LFU keeps the hot set through the fly-throughs";
  EXPECT_LT(lru, 0.75) << "LRU loses it to every fly-through";
}

// Yesterday's hot set must not stay forever: after a phase change the new hot set takes
// the cache over because the old counters decay; without ageing it never does.
TEST(LfuTrace, AgeingLetsANewHotSetIn) {
  std::mt19937 rng(2);
  std::vector<Access> trace;
  // Phase A: 100 blocks, ~300 visits each, over 10 periods.
  for (int i = 0; i < 30000; ++i) trace.push_back({static_cast<uint32_t>(i / 3000), static_cast<uint32_t>(rng() % 100)});
  // Phase B: another 100 blocks, ~60 visits each, over the next 20 periods.
  const size_t b_start = trace.size();
  for (int i = 0; i < 6000; ++i) {
    trace.push_back({10 + static_cast<uint32_t>(i / 300), 500 + static_cast<uint32_t>(rng() % 100)});
  }
  const size_t b_late = b_start + 3000;  // the second half of phase B
  double aged = replay_lfu(trace, 120, b_late, true);
  double frozen = replay_lfu(trace, 120, b_late, false);
  EXPECT_GT(aged, 0.9) << "with ageing";
  EXPECT_LT(frozen, 0.5) << "without ageing the old hot set holds 100 of the 120 slots";
}

}  // namespace
}  // namespace voltree::daemon
