#include "storage/summary_tables.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <set>

#include "storage/layout.h"
#include "storage/quantizer.h"
#include "storage/reconstruct.h"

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
    // The import's coder: the non-zero cells in any order (here shuffled).
    std::vector<int> touched;
    for (int cell = 0; cell < 65536; ++cell) {
      if (dense[cell] != 0) touched.push_back(cell);
    }
    std::shuffle(touched.begin(), touched.end(), rng);
    std::vector<uint32_t> scratch = dense;
    std::string coded = zigzag_rle_encode_touched(scratch.data(), touched);
    EXPECT_EQ(scratch, std::vector<uint32_t>(65536, 0)) << "cleared for the next table";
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
  std::vector<int> touched;
  for (int a = 255; a >= 0; --a) touched.push_back(a * 256 + a);
  EXPECT_EQ(zigzag_rle_encode_touched(dense.data(), touched).size(), 512u);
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

namespace voltree {
namespace {

// The import's separable integer interpolation against trilinear interpolation written
// out: per axis the parent coordinate u = (c + 0.5) / 2 - 0.5, weights from its fraction.
TEST(InterpolateParent, SeparableIntegersEqualTrilinear) {
  const Layout L({37, 21, 50}, {8, 4, 8});
  std::mt19937 rng(5);
  const Dims3 b = L.block();
  const int64_t apron = (b.x + 2) * (b.y + 2) * (b.z + 2);
  int checked = 0;
  for (int level = 1; level < L.levels(); ++level) {
    for (NodeId n : L.level_nodes(level)) {
      std::vector<int16_t> parent(static_cast<size_t>(apron));
      for (auto& v : parent) v = static_cast<int16_t>(static_cast<int>(rng() % 65536) - 32768);
      std::vector<int32_t> x64;
      interpolate_parent_x64(L, n, DataType::kI16, parent.data(), &x64);
      std::vector<double> as_double;
      interpolate_parent(L, n, DataType::kI16, parent.data(), &as_double);
      const Box3 ct = L.tile(n), pt = L.tile(L.parent(n));
      const Dims3 s = L.valid_tile(n).size();
      ASSERT_EQ(x64.size(), static_cast<size_t>(s.count()));
      size_t k = 0;
      for (int64_t z = 0; z < s.z; ++z)
        for (int64_t y = 0; y < s.y; ++y)
          for (int64_t x = 0; x < s.x; ++x, ++k) {
            const int64_t c[3] = {ct.lo.x + x, ct.lo.y + y, ct.lo.z + z};
            int64_t i0[3];
            double f[3];
            for (int a = 0; a < 3; ++a) {
              const double u = (c[a] + 0.5) / 2 - 0.5 - pt.lo[a];
              i0[a] = static_cast<int64_t>(std::floor(u));
              f[a] = u - i0[a];
            }
            double want = 0;
            for (int corner = 0; corner < 8; ++corner) {
              double w = 1;
              int64_t p[3];
              for (int a = 0; a < 3; ++a) {
                const bool hi = corner >> a & 1;
                w *= hi ? f[a] : 1 - f[a];
                p[a] = i0[a] + (hi ? 1 : 0);
              }
              want += w * parent[static_cast<size_t>(apron_index(b, p[0], p[1], p[2]))];
            }
            ASSERT_EQ(x64[k], want * 64) << n.ToString() << " voxel " << x << "," << y << "," << z;
            ASSERT_EQ(as_double[k], want);
          }
      ++checked;
    }
  }
  EXPECT_GT(checked, 50);
}

}  // namespace
}  // namespace voltree
