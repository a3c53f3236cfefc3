#include "storage/node_codec.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <string>
#include <vector>

#include "storage/haar.h"
#include "storage/layout.h"
#include "storage/reconstruct.h"
#include "storage/voxel.h"
#include "storage_test_util.h"

namespace voltree {
namespace {

// A node's block and its parent's, as the store relates them: the parent's octant over
// the node holds the node's low-pass (haar_lowpass_cell of each 2x2x2 cell), the rest of
// the parent anything. Voxels: a smooth field plus noise of `noise` amplitude, in [lo, hi].
template <typename T>
void make_pair(const Layout& L, NodeId n, double lo, double hi, double noise, uint32_t seed,
               std::vector<T>* node, std::vector<T>* parent) {
  const Dims3 b = L.block();
  node->assign(static_cast<size_t>(L.voxels_with_apron()), T{});
  parent->assign(node->size(), T{});
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-1, 1);
  for (int64_t z = 0; z < b.z; ++z)
    for (int64_t y = 0; y < b.y; ++y)
      for (int64_t x = 0; x < b.x; ++x) {
        const double s = 0.5 + 0.45 * std::sin(0.3 * x + 0.2 * y) * std::cos(0.25 * z + 0.1 * x);
        double v = lo + (hi - lo) * s + noise * u(rng);
        if (noise < 0) v = ((x + y + z) % 2) ? hi : lo;  // the extremes, alternating
        v = std::clamp(v, lo, hi);
        (*node)[static_cast<size_t>(apron_index(b, x, y, z))] = static_cast<T>(std::llround(v));
      }
  for (auto& p : *parent) p = static_cast<T>(std::llround(lo + (hi - lo) * 0.5 * (1 + u(rng))));
  const int oct = Layout::octant(n);
  const int64_t px = (oct & 1) * b.x / 2, py = ((oct >> 1) & 1) * b.y / 2, pz = ((oct >> 2) & 1) * b.z / 2;
  using W = LiftInt<T>;
  auto at = [&](int64_t x, int64_t y, int64_t z) { return to_lift<T>((*node)[static_cast<size_t>(apron_index(b, x, y, z))]); };
  for (int64_t z = 0; z < b.z / 2; ++z)
    for (int64_t y = 0; y < b.y / 2; ++y)
      for (int64_t x = 0; x < b.x / 2; ++x) {
        const W l = haar_lowpass_cell<W>(at(2 * x, 2 * y, 2 * z), at(2 * x + 1, 2 * y, 2 * z), at(2 * x, 2 * y + 1, 2 * z),
                                         at(2 * x + 1, 2 * y + 1, 2 * z), at(2 * x, 2 * y, 2 * z + 1),
                                         at(2 * x + 1, 2 * y, 2 * z + 1), at(2 * x, 2 * y + 1, 2 * z + 1),
                                         at(2 * x + 1, 2 * y + 1, 2 * z + 1));
        (*parent)[static_cast<size_t>(apron_index(b, px + x, py + y, pz + z))] = from_lift<T>(l);
      }
}

template <typename T>
void round_trip(DataType dtype, double lo, double hi, double noise, const Dims3& block, bool narrow) {
  const Layout L({block.x * 4, block.y * 4, block.z * 4}, block);
  NodeId kids[8];
  ASSERT_EQ(L.children(L.root(), kids), 8);
  for (int k = 0; k < 8; ++k) {
    std::vector<T> node, parent;
    make_pair<T>(L, kids[k], lo, hi, noise, 17u + static_cast<uint32_t>(k), &node, &parent);
    EncodedNode enc;
    ASSERT_TRUE(encode_node(L, kids[k], dtype, node.data(), 0, 1, false, &enc).ok());
    ASSERT_FALSE(enc.constant);
    std::vector<T> out(node.size(), T{});
    ASSERT_TRUE(decode_node(L, kids[k], dtype, enc.coef, parent.data(), narrow, out.data()).ok());
    const Dims3 b = L.block();
    int64_t wrong = 0;
    for (int64_t z = 0; z < b.z; ++z)
      for (int64_t y = 0; y < b.y; ++y)
        for (int64_t x = 0; x < b.x; ++x) {
          const size_t i = static_cast<size_t>(apron_index(b, x, y, z));
          wrong += out[i] != node[i];
        }
    EXPECT_EQ(wrong, 0) << "child " << k << " block " << block.ToString() << " coef format "
                        << static_cast<int>(enc.coef[0]);
  }
}

TEST(NodeCodec, LosslessDetailsRoundTripInEveryTypeAndOctant) {
  round_trip<uint8_t>(DataType::kU8, 0, 255, 40, {16, 16, 16}, false);
  round_trip<uint8_t>(DataType::kU8, 0, 255, 255, {8, 4, 6}, false);
  round_trip<int8_t>(DataType::kI8, -128, 127, 200, {4, 4, 4}, false);
  round_trip<int16_t>(DataType::kI16, -1024, 3000, 300, {16, 16, 16}, false);
  round_trip<int16_t>(DataType::kI16, -1024, 3000, 300, {16, 16, 16}, true);
  round_trip<int16_t>(DataType::kI16, -32768, 32767, 30000, {8, 8, 8}, false);
  round_trip<uint16_t>(DataType::kU16, 0, 65535, 65535, {8, 8, 8}, false);
  round_trip<uint32_t>(DataType::kU32, 0, 4294967295.0, 1e9, {4, 8, 4}, false);
  round_trip<int32_t>(DataType::kI32, -2147483648.0, 2147483647.0, 2e9, {4, 4, 8}, false);
  round_trip<uint8_t>(DataType::kU8, 0, 255, 40, {2, 2, 2}, false);
}

TEST(NodeCodec, AlternatingExtremesRoundTrip) {
  round_trip<uint8_t>(DataType::kU8, 0, 255, -1, {8, 8, 8}, false);
  round_trip<int8_t>(DataType::kI8, -128, 127, -1, {8, 8, 8}, false);
  round_trip<uint16_t>(DataType::kU16, 0, 65535, -1, {8, 8, 8}, false);
  round_trip<int16_t>(DataType::kI16, -32768, 32767, -1, {8, 8, 8}, false);
  round_trip<uint32_t>(DataType::kU32, 0, 4294967295.0, -1, {8, 8, 8}, false);
  round_trip<int32_t>(DataType::kI32, -2147483648.0, 2147483647.0, -1, {8, 8, 8}, false);
}

// Blocks past the volume's edge: their parents hold clamped copies where the blocks' own
// low-pass lies outside the level, and format 5 must predict from the same values on both
// sides (a volume of odd sizes, with blocks of three, one and six valid voxels).
TEST(NodeCodec, BlocksPastTheVolumesEdgeRoundTrip) {
  testing::TempDir dir;
  const Dims3 d{19, 17, 22};
  std::vector<char> bytes(static_cast<size_t>(d.count()));
  std::mt19937 rng(5);
  for (auto& c : bytes) c = static_cast<char>(rng() % 7 + 60);
  ImportOptions opt;
  opt.block = {8, 8, 8};
  auto s = testing::import_bytes(dir, "x", bytes, d, DataType::kU8, opt);
  ASSERT_TRUE(s.ok());
  const Layout& L = (*s)->layout();
  const auto got = testing::reconstruct_level(**s, L.leaf_level());
  int shown = 0;
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        const size_t i = static_cast<size_t>((z * d.y + y) * d.x + x);
        if (got[i] != bytes[i] && shown++ < 5) ADD_FAILURE() << "voxel " << x << "," << y << "," << z;
      }
  EXPECT_EQ(shown, 0);
}
}  // namespace
}  // namespace voltree
