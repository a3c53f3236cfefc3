// The context-modelled correspondence-table coding of format 5 (storage/table_coder.h).
#include "storage/table_coder.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cstring>
#include <random>

namespace voltree {
namespace {

// A table as the import builds it: dense cells, then the non-zero ones in zigzag order
// (what zigzag_rle_decode and corr_table_decode hand out).
CorrTable zigzag_table(const std::vector<uint32_t>& dense) {
  CorrTable t;
  for (int k = 0; k < 65536; ++k) {
    int p, c;
    zigzag_cell(k, &p, &c);
    if (const uint32_t n = dense[static_cast<size_t>(p * 256 + c)])
      t.entries.push_back({static_cast<uint8_t>(p), static_cast<uint8_t>(c), n});
  }
  return t;
}

void expect_same(const CorrTable& a, const CorrTable& b) {
  ASSERT_EQ(a.entries.size(), b.entries.size());
  for (size_t i = 0; i < a.entries.size(); ++i) {
    EXPECT_EQ(a.entries[i].parent, b.entries[i].parent) << i;
    EXPECT_EQ(a.entries[i].child, b.entries[i].child) << i;
    EXPECT_EQ(a.entries[i].count, b.entries[i].count) << i;
  }
}

// Smooth tables near the diagonal (as real ones are), scattered ones, a full one, counts
// up to 2^32 - 1, the corners of the table, and the empty table: each comes back in
// zigzag order, cell for cell.
TEST(TableCoder, RoundTripsEveryShapeOfTable) {
  std::mt19937 rng(11);
  for (int trial = 0; trial < 40; ++trial) {
    std::vector<uint32_t> dense(65536, 0);
    if (trial == 0) {
      for (auto& c : dense) c = 1 + rng() % 5;
    } else if (trial == 1) {
      dense[0] = 0xffffffffu;
      dense[255] = 1;
      dense[255 * 256] = 0x80000000u;
      dense[65535] = 3;
    } else if (trial == 2) {
      // empty
    } else if (trial % 2) {
      std::normal_distribution<double> spread(0, 1 + trial % 7);
      const int centre = static_cast<int>(rng() % 200) + 20;
      for (int i = 0; i < 30000; ++i) {
        const int p = std::clamp(centre + static_cast<int>(spread(rng) * 6), 0, 255);
        const int c = std::clamp(p + static_cast<int>(spread(rng)), 0, 255);
        dense[static_cast<size_t>(p * 256 + c)]++;
      }
    } else {
      for (int i = 0, n = static_cast<int>(rng() % 4000); i < n; ++i) dense[rng() % 65536] = rng() % 100000 + 1;
    }
    const CorrTable t = zigzag_table(dense);
    const std::string coded = corr_table_encode(t);
    CorrTable back;
    ASSERT_TRUE(corr_table_decode(coded, &back).ok()) << "trial " << trial;
    expect_same(t, back);
    // The dense entry point codes the same bytes, and clears the cells it used.
    std::vector<int> touched;
    for (int i = 0; i < 65536; ++i) {
      if (dense[static_cast<size_t>(i)]) touched.push_back(i);
    }
    std::shuffle(touched.begin(), touched.end(), rng);
    EXPECT_EQ(corr_table_encode_touched(dense.data(), touched), coded) << "trial " << trial;
    EXPECT_EQ(std::count(dense.begin(), dense.end(), 0u), 65536);
  }
}

// The decoder's contract, over tables as the import makes them and at their edges: the
// entries the encoder was given, in any order, come back exactly, sorted into the zigzag
// order (summary_tables.h: diagonals 0, +1, -1, ..., parents ascending on each). Many
// tables on one thread, so each decodes after a differently shaped one.
TEST(TableCoder, DecodesEveryTableToItsCellsInZigzagOrder) {
  std::mt19937 rng(29);
  int tables = 0;
  for (int trial = 0; trial < 240; ++trial) {
    std::vector<uint32_t> dense(65536, 0);
    auto set = [&](int p, int c, uint32_t n) { dense[static_cast<size_t>(p * 256 + c)] = n; };
    const uint32_t huge = (1u << 27) - 1 - rng() % 1000;  // a cell of 2^27 voxels (a 512^3 node)
    switch (trial % 8) {
      case 0: {  // a dense band along the diagonal, counts from 1 to huge
        const int lo = static_cast<int>(rng() % 200), hi = lo + 1 + static_cast<int>(rng() % 55);
        const int width = 1 + static_cast<int>(rng() % 6);
        for (int p = lo; p <= hi; ++p)
          for (int c = std::max(0, p - width); c <= std::min(255, p + width); ++c)
            set(p, c, 1 + rng() % (trial % 16 == 0 ? huge : 5000));
        break;
      }
      case 1:  // sparse: a few scattered cells
        for (int i = 0, n = 1 + static_cast<int>(rng() % 40); i < n; ++i) dense[rng() % 65536] = 1 + rng() % 300;
        break;
      case 2:  // one cell, anywhere, a count up to huge
        dense[rng() % 65536] = 1 + rng() % huge;
        break;
      case 3: {  // the edge levels: rows and columns 0 and 255, the corners
        for (int i = 0; i < 256; ++i) {
          if (rng() % 3 == 0) set(0, i, 1 + rng() % 100);
          if (rng() % 3 == 0) set(255, i, 1 + rng() % 100);
          if (rng() % 3 == 0) set(i, 0, 1 + rng() % 100);
          if (rng() % 3 == 0) set(i, 255, 1 + rng() % 100);
        }
        set(0, 255, huge);
        set(255, 0, 1);
        break;
      }
      case 4:  // a constant child: one column (a parent range onto one level)
        for (int p = 0; p < 256; ++p)
          if (rng() % 2) set(p, static_cast<int>(trial % 256), 1 + rng() % 70000);
        break;
      case 5:  // the empty table
        break;
      case 6: {  // smooth mass near the diagonal, as real nodes give (a Gaussian blob)
        std::normal_distribution<double> spread(0, 1 + trial % 5);
        const int centre = static_cast<int>(rng() % 256);
        for (int i = 0; i < 40000; ++i) {
          const int p = std::clamp(centre + static_cast<int>(spread(rng) * 8), 0, 255);
          const int c = std::clamp(p + static_cast<int>(spread(rng)), 0, 255);
          dense[static_cast<size_t>(p * 256 + c)] += 1 + rng() % 64;
        }
        break;
      }
      default:  // every cell, counts spanning every bit length up to huge
        for (auto& c : dense) c = 1 + (static_cast<uint32_t>(rng()) >> (5 + rng() % 27));
        break;
    }
    // The encoder's input in an arbitrary order; the expected output sorted into zigzag order.
    CorrTable given;
    for (int cell = 0; cell < 65536; ++cell)
      if (const uint32_t n = dense[static_cast<size_t>(cell)])
        given.entries.push_back({static_cast<uint8_t>(cell >> 8), static_cast<uint8_t>(cell & 0xff), n});
    std::shuffle(given.entries.begin(), given.entries.end(), rng);
    CorrTable expected = given;
    std::sort(expected.entries.begin(), expected.entries.end(), [](const CorrEntry& a, const CorrEntry& b) {
      return zigzag_index(a.parent, a.child) < zigzag_index(b.parent, b.child);
    });
    CorrTable back;
    back.entries.push_back({1, 2, 3});  // decode replaces what the table held
    ASSERT_TRUE(corr_table_decode(corr_table_encode(given), &back).ok()) << "trial " << trial;
    expect_same(expected, back);
    if (::testing::Test::HasFailure()) FAIL() << "trial " << trial;
    ++tables;
  }
  EXPECT_EQ(tables, 240);
}

// A smooth table costs far less than its cells' (run, count) varints.
TEST(TableCoder, SmoothTablesTakeFewBitsPerCell) {
  std::mt19937 rng(3);
  std::normal_distribution<double> noise(0, 2);
  std::vector<uint32_t> dense(65536, 0);
  for (int i = 0; i < 32768; ++i) {
    const int p = static_cast<int>(rng() % 120) + 60;
    const int c = std::clamp(p + static_cast<int>(std::lround(noise(rng))), 0, 255);
    dense[static_cast<size_t>(p * 256 + c)]++;
  }
  const CorrTable t = zigzag_table(dense);
  const std::string coded = corr_table_encode(t);
  EXPECT_LT(coded.size(), zigzag_rle_encode(t).size() / 2) << t.entries.size() << " cells";
}

// Every truncation and every flipped bit either decodes to some table or is Corruption:
// never a crash, an endless loop or a read past the value (ASan in make test-asan).
TEST(TableCoder, DamagedCodesAreCorruptionOrATableNeverACrash) {
  std::vector<uint32_t> dense(65536, 0);
  std::mt19937 rng(5);
  for (int i = 0; i < 5000; ++i) dense[static_cast<size_t>((100 + rng() % 50) * 257 + rng() % 5)] += 1;
  const std::string coded = corr_table_encode(zigzag_table(dense));
  CorrTable t;
  for (size_t keep = 0; keep < coded.size(); ++keep) {
    Status s = corr_table_decode(std::string_view(coded).substr(0, keep), &t);
    EXPECT_TRUE(s.ok() || s.IsCorruption()) << s.ToString();
  }
  EXPECT_FALSE(corr_table_decode(std::string_view(coded).substr(0, 8), &t).ok());
  // A header whose box is any other box (empty diagonals included, which no encoder
  // writes): a table or Corruption.
  for (int pmin = 0; pmin < 256; pmin += 51)
    for (int dmin = -255; dmin <= 255; dmin += 85) {
      std::string d = coded;
      size_t pos = 1;  // the box follows the coding byte and K's varint
      while (static_cast<uint8_t>(d[pos]) & 0x80) ++pos;
      ++pos;
      d[pos] = static_cast<char>(pmin);
      d[pos + 1] = static_cast<char>(255);
      const uint16_t dl = static_cast<uint16_t>(dmin + 255), dh = 510;
      std::memcpy(d.data() + pos + 2, &dl, 2);
      std::memcpy(d.data() + pos + 4, &dh, 2);
      Status s = corr_table_decode(d, &t);
      EXPECT_TRUE(s.ok() || s.IsCorruption()) << s.ToString();
    }
  for (size_t i = 0; i < coded.size(); ++i) {
    std::string d = coded;
    d[i] = static_cast<char>(d[i] ^ (1 << (i % 8)));
    Status s = corr_table_decode(d, &t);
    EXPECT_TRUE(s.ok() || s.IsCorruption()) << s.ToString();
  }
}

}  // namespace
}  // namespace voltree
