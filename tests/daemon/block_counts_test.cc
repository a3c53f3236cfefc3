// BlockCounts against std::map on random increments and decrements (growth and the
// backward-shift deletion included).
#include "daemon/block_counts.h"

#include <gtest/gtest.h>

#include <map>
#include <random>

namespace voltree::daemon {
namespace {

TEST(BlockCounts, AgreesWithAMapThroughGrowthAndDeletion) {
  std::mt19937 rng(7);
  BlockCounts counts;
  std::map<std::pair<uint32_t, uint64_t>, uint32_t> want;
  auto key = [](uint32_t ds, uint64_t node) { return BlockKey{ds, NodeId(node)}; };
  for (int step = 0; step < 200000; ++step) {
    const uint32_t ds = rng() % 3;
    const uint64_t node = rng() % 3000;  // collisions and long probe runs
    auto& w = want[{ds, node}];
    if (rng() % 3 != 0) {
      ASSERT_EQ(counts.increment(key(ds, node)), ++w);
    } else if (w == 0) {
      ASSERT_EQ(counts.decrement(key(ds, node)), BlockCounts::kAbsent);
    } else {
      ASSERT_EQ(counts.decrement(key(ds, node)), --w);
    }
    if (w == 0) want.erase({ds, node});
    if (step % 997 == 0) {
      ASSERT_EQ(counts.size(), want.size());
      for (const auto& [k, v] : want) ASSERT_TRUE(counts.contains(key(k.first, k.second)));
    }
  }
  for (const auto& [k, v] : want) {
    for (uint32_t i = v; i-- > 0;) ASSERT_EQ(counts.decrement(key(k.first, k.second)), i);
  }
  EXPECT_TRUE(counts.empty());
  EXPECT_FALSE(counts.contains(key(0, 1)));
}

}  // namespace
}  // namespace voltree::daemon
