#include "storage/summary_tables.h"

#include <gtest/gtest.h>

#include <random>
#include <set>

#include "storage/quantizer.h"

namespace voltree {
namespace {

TEST(Zigzag, PathVisitsEveryCellOnceDiagonalFirst) {
  std::set<int> seen;
  for (int k = 0; k < 65536; ++k) {
    int p, c;
    zigzag_cell(k, &p, &c);
    ASSERT_TRUE(seen.insert(p * 256 + c).second);
    ASSERT_EQ(zigzag_index(p, c), k);
    if (k < 256) {
      EXPECT_EQ(p, c);  // the main diagonal comes first
    }
  }
  int p, c;
  zigzag_cell(256, &p, &c);
  EXPECT_EQ(c - p, 1);
  zigzag_cell(256 + 255, &p, &c);
  EXPECT_EQ(c - p, -1);
}

TEST(Zigzag, RleRoundTripRandomSparseAndDense) {
  std::mt19937 rng(7);
  for (int trial = 0; trial < 20; ++trial) {
    std::vector<uint32_t> dense(65536, 0);
    int n = trial == 0 ? 65536 : static_cast<int>(rng() % 3000);
    for (int i = 0; i < n; ++i) {
      int a = rng() % 256, d = static_cast<int>(rng() % 21) - 10;
      int b = std::clamp(a + d, 0, 255);
      if (trial == 0) { a = i / 256; b = i % 256; }
      dense[a * 256 + b] += 1 + rng() % 100000;
    }
    std::string coded = zigzag_rle_encode_dense(dense.data());
    CorrTable t;
    ASSERT_TRUE(zigzag_rle_decode(coded, &t).ok());
    std::vector<uint32_t> back(65536, 0);
    for (const auto& e : t.entries) back[e.parent * 256 + e.child] += e.count;
    ASSERT_EQ(back, dense);
    EXPECT_EQ(zigzag_rle_encode(t), coded);  // sparse and dense coders agree
  }
}

TEST(Zigzag, DiagonalTablesCodeSmall) {
  std::vector<uint32_t> dense(65536, 0);
  for (int a = 0; a < 256; ++a) dense[a * 256 + a] = 100;
  // 256 cells on the diagonal: a zero run (1 byte) and a count (1 byte) each.
  EXPECT_EQ(zigzag_rle_encode_dense(dense.data()).size(), 512u);
}

TEST(Zigzag, TruncatedOrOverlongCodesAreCorruption) {
  CorrTable t;
  EXPECT_TRUE(zigzag_rle_decode(std::string("\x80", 1), &t).IsCorruption());
  std::string past;
  past.push_back(static_cast<char>(0xff));
  past.push_back(static_cast<char>(0xff));
  past.push_back(static_cast<char>(0x7f));  // run of 2^21 - 1
  past.push_back(1);
  EXPECT_TRUE(zigzag_rle_decode(past, &t).IsCorruption());
  Histogram h;
  EXPECT_TRUE(histogram_decode(std::string("\x80\x02\x01", 3), &h).IsCorruption());
}

TEST(Histogram, RoundTrip) {
  Histogram h;
  h.count[0] = 5;
  h.count[17] = 1u << 30;
  h.count[255] = 3;
  Histogram back;
  ASSERT_TRUE(histogram_decode(histogram_encode(h), &back).ok());
  EXPECT_EQ(back.count, h.count);
  EXPECT_EQ(back.total(), h.total());
}

TEST(Quantizer, UniformCoversRangeAndLevelValuesQuantiseBack) {
  Quantizer q = Quantizer::Uniform(-1024, 2986);
  EXPECT_EQ(q.quantize(-1024), 0);
  EXPECT_EQ(q.quantize(2986), 255);
  EXPECT_EQ(q.quantize(-5000), 0);
  for (int k = 0; k < 256; ++k) EXPECT_EQ(q.quantize(q.level_value(k)), k);
  Quantizer id = Quantizer::Identity();
  EXPECT_EQ(id.quantize(17.4), 17);
  EXPECT_EQ(id.quantize(17.6), 18);
  EXPECT_EQ(id.level_value(200), 200);
}

}  // namespace
}  // namespace voltree
