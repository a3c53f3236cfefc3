#include "storage/haar.h"

#include <gtest/gtest.h>

#include <random>
#include <vector>

namespace voltree {
namespace {

template <typename W>
void round_trip(Dims3 b, W lo, W hi, uint32_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<W> dist(lo, hi);
  std::vector<W> v(b.count()), orig, tmp(b.count());
  for (auto& x : v) x = dist(rng);
  orig = v;
  haar_forward<W>(v.data(), b, tmp.data());
  // The low-pass octant holds exactly what haar_lowpass_cell computes.
  for (int64_t z = 0; z < b.z / 2; ++z)
    for (int64_t y = 0; y < b.y / 2; ++y)
      for (int64_t x = 0; x < b.x / 2; ++x) {
        auto o = [&](int dx, int dy, int dz) {
          return orig[((2 * z + dz) * b.y + 2 * y + dy) * b.x + 2 * x + dx];
        };
        W want = haar_lowpass_cell<W>(o(0, 0, 0), o(1, 0, 0), o(0, 1, 0), o(1, 1, 0), o(0, 0, 1),
                                      o(1, 0, 1), o(0, 1, 1), o(1, 1, 1));
        ASSERT_EQ(v[(z * b.y + y) * b.x + x], want);
      }
  EXPECT_NE(v, orig);
  haar_inverse<W>(v.data(), b, tmp.data());
  EXPECT_EQ(v, orig);
}

TEST(Haar, RoundTripInt16Range) { round_trip<int32_t>({32, 32, 32}, -32768, 32767, 1); }
TEST(Haar, RoundTripNonCubic) { round_trip<int32_t>({32, 16, 64}, 0, 255, 2); }
TEST(Haar, RoundTripSmall) { round_trip<int32_t>({2, 2, 2}, -5, 5, 3); }
TEST(Haar, RoundTripU8In16Bits) { round_trip<int16_t>({32, 32, 32}, 0, 255, 5); }
TEST(Haar, RoundTripFloatBitsRange) {
  round_trip<int64_t>({8, 8, 8}, -2147483647LL, 2147483647LL, 4);
}

TEST(Haar, LowpassIsFloorMeanOfPairs) {
  // floor((a + b) / 2), also for negatives.
  EXPECT_EQ(haar_lowpass_cell<int32_t>(-3, -4, -3, -4, -3, -4, -3, -4), -4);
  EXPECT_EQ(haar_lowpass_cell<int32_t>(1, 2, 1, 2, 1, 2, 1, 2), 1);
  EXPECT_EQ(haar_lowpass_cell<int32_t>(8, 8, 8, 8, 8, 8, 8, 8), 8);
}

}  // namespace
}  // namespace voltree
