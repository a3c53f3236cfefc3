#include "storage/codec.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>
#include <string>
#include <vector>

namespace voltree {
namespace {

// Mostly small values with a few wide ones (the detail statistics the sparse high bytes
// are for), wide values forced at the first and last positions and next to each other.
std::vector<int64_t> details(size_t n, int64_t wide_max, double wide_share, uint32_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<int64_t> small(-100, 100), wide(-wide_max, wide_max);
  std::bernoulli_distribution is_wide(wide_share);
  std::vector<int64_t> v(n);
  for (auto& x : v) x = is_wide(rng) ? wide(rng) : small(rng);
  v.front() = wide_max;
  v.back() = -wide_max;
  v[n / 2] = wide_max;
  v[n / 2 + 1] = -wide_max;
  return v;
}

template <typename V>
void round_trip(const std::vector<int64_t>& v) {
  std::string coded;
  encode_section(v.data(), v.size(), 3, &coded);
  coded += "tail";  // the next section's bytes must be left alone
  size_t pos = 0;
  std::vector<V> got(v.size());
  ASSERT_TRUE(decode_section<V>(coded, &pos, v.size(), got.data()).ok());
  EXPECT_EQ(coded.substr(pos), "tail");
  for (size_t i = 0; i < v.size(); ++i) ASSERT_EQ(static_cast<int64_t>(got[i]), v[i]) << i;
}

TEST(Codec, SectionRoundTripsInEveryWidth) {
  round_trip<int32_t>(std::vector<int64_t>(28672, 0));        // width 0
  round_trip<int32_t>(details(28672, 127, 0, 1));             // width 1
  round_trip<int32_t>(details(28672, 32767, 0.05, 2));        // 2: i16 details
  round_trip<int32_t>(details(10632, 1 << 20, 0.3, 3));       // 3
  round_trip<int32_t>(details(1000, 1 << 30, 0.9, 4));        // 4, nearly all wide
  round_trip<int64_t>(details(4096, int64_t{1} << 40, 0.1, 5));  // 6
  round_trip<int64_t>(details(4096, int64_t{1} << 62, 0.5, 6));  // 8: f32 bits lifted
}

TEST(Codec, SparseHighBytesAreSmallerThanDensePlanes) {
  // 5% wide values: the high bytes cost well under a bit per value.
  std::vector<int64_t> v = details(28672, 32767, 0.05, 7);
  std::string coded;
  encode_section(v.data(), v.size(), 3, &coded);
  std::string low_only;
  std::vector<int64_t> clipped(v);
  for (auto& x : clipped) x = std::clamp<int64_t>(x, -100, 100);
  encode_section(clipped.data(), clipped.size(), 3, &low_only);
  EXPECT_LT(coded.size() - low_only.size(), v.size() * 0.05 * 4);
}

TEST(Codec, DamagedSectionIsCorruptionNeverACrash) {
  std::vector<int64_t> v = details(4096, 32767, 0.1, 8);
  std::string coded;
  encode_section(v.data(), v.size(), 3, &coded);
  std::vector<int32_t> got(v.size());
  // Every truncation, and a too-narrow V.
  for (size_t cut = 0; cut < coded.size(); cut += 7) {
    size_t pos = 0;
    EXPECT_FALSE(decode_section<int32_t>(coded.substr(0, cut), &pos, v.size(), got.data()).ok()) << cut;
  }
  std::vector<int64_t> wide(v.size(), int64_t{1} << 40);
  std::string w6;
  encode_section(wide.data(), wide.size(), 3, &w6);
  size_t pos = 0;
  EXPECT_TRUE(decode_section<int32_t>(w6, &pos, wide.size(), got.data()).IsCorruption());
  // The wrong value count.
  pos = 0;
  EXPECT_TRUE(decode_section<int32_t>(coded, &pos, v.size() - 1, got.data()).IsCorruption());
}

}  // namespace
}  // namespace voltree
