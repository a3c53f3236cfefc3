// NodeId: the Morton encoding against its bit-by-bit definition (the format's key order
// depends on it), and the branch-free moves at the edges of the 19-bit range.
#include <gtest/gtest.h>

#include <array>
#include <cstring>
#include <random>
#include <vector>

#include "storage/node_id.h"

namespace voltree {
namespace {

// The definition: bit i of x, y, z goes to bit 3i, 3i+1, 3i+2.
uint64_t reference_code(int level, uint64_t x, uint64_t y, uint64_t z) {
  uint64_t m = 0;
  for (int i = 0; i < NodeId::kBitsPerAxis; ++i) {
    m |= ((x >> i) & 1) << (3 * i);
    m |= ((y >> i) & 1) << (3 * i + 1);
    m |= ((z >> i) & 1) << (3 * i + 2);
  }
  return (static_cast<uint64_t>(level) << 58) | m;
}

TEST(NodeId, MortonMatchesItsDefinition) {
  std::mt19937_64 rng(19);
  const uint64_t top = (1ull << NodeId::kBitsPerAxis) - 1;
  std::vector<std::array<uint64_t, 3>> cases{{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {0, 0, 1}, {top, top, top},
                                             {top, 0, 0}, {0, 0, top}, {12345, 67890, 424242}};
  for (int k = 0; k < 10000; ++k) cases.push_back({rng() & top, rng() & top, rng() & top});
  for (const auto& [x, y, z] : cases) {
    const int level = static_cast<int>(rng() % NodeId::kMaxLevels);
    const NodeId n = NodeId::Make(level, static_cast<int64_t>(x), static_cast<int64_t>(y), static_cast<int64_t>(z));
    ASSERT_EQ(n.raw(), reference_code(level, x, y, z)) << x << "," << y << "," << z;
    EXPECT_EQ(n.level(), level);
    const Int3 p = n.position();
    ASSERT_EQ(p.x, static_cast<int64_t>(x));
    ASSERT_EQ(p.y, static_cast<int64_t>(y));
    ASSERT_EQ(p.z, static_cast<int64_t>(z));
  }
  EXPECT_EQ(NodeId::Make(0, 1, 0, 0).raw(), 1u);
  EXPECT_EQ(NodeId::Make(0, 0, 1, 0).raw(), 2u);
  EXPECT_EQ(NodeId::Make(0, 0, 0, 1).raw(), 4u);
  EXPECT_EQ(NodeId::Make(2, 3, 1, 0).ToString(), "L2(3,1,0)");
}

TEST(NodeId, KeysSortByLevelThenMorton) {
  uint8_t a[8], b[8];
  NodeId::Make(1, 1, 1, 1).EncodeKey(a);
  NodeId::Make(2, 0, 0, 0).EncodeKey(b);
  EXPECT_LT(std::memcmp(a, b, 8), 0);
  NodeId::Make(2, 1, 0, 0).EncodeKey(a);
  NodeId::Make(2, 0, 1, 0).EncodeKey(b);
  EXPECT_LT(std::memcmp(a, b, 8), 0);
  EXPECT_EQ(NodeId::DecodeKey(b), NodeId::Make(2, 0, 1, 0));
}

}  // namespace
}  // namespace voltree
