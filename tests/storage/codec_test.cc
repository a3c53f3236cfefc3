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
void round_trip(const std::vector<int64_t>& v, SectionCoding coding = SectionCoding::kEscaped) {
  std::string coded;
  encode_section(v.data(), v.size(), 3, &coded, coding);
  coded += "tail";  // the next section's bytes must be left alone
  size_t pos = 0;
  std::vector<V> got(v.size());
  ASSERT_TRUE(decode_section<V>(coded, &pos, v.size(), got.data()).ok());
  EXPECT_EQ(coded.substr(pos), "tail");
  for (size_t i = 0; i < v.size(); ++i) ASSERT_EQ(static_cast<int64_t>(got[i]), v[i]) << i;
}

class SectionCodings : public ::testing::TestWithParam<SectionCoding> {};

TEST_P(SectionCodings, RoundTripInEveryWidth) {
  const SectionCoding c = GetParam();
  round_trip<int32_t>(std::vector<int64_t>(28672, 0), c);        // width 0
  round_trip<int32_t>(details(28672, 127, 0, 1), c);             // width 1
  round_trip<int32_t>(details(28672, 32767, 0.05, 2), c);        // 2: i16 details
  round_trip<int32_t>(details(10632, 1 << 20, 0.3, 3), c);       // 3
  round_trip<int32_t>(details(1000, 1 << 30, 0.9, 4), c);        // 4, nearly all wide
  round_trip<int64_t>(details(4096, int64_t{1} << 40, 0.1, 5), c);  // 6
  round_trip<int64_t>(details(4096, int64_t{1} << 62, 0.5, 6), c);  // 8: f32 bits lifted
}

// The escape's edges: every zigzagged value around the literal limit L = 256 - C and
// around each power of two (where the class, so the number of extra bits, changes), the
// widest values of every width, and the extremes of int64.
TEST_P(SectionCodings, RoundTripAtEveryClassEdge) {
  std::vector<int64_t> v;
  for (int64_t u = 180; u < 300; ++u) v.push_back(zigzag_decode(static_cast<uint64_t>(u)));
  for (int k = 8; k < 64; ++k)
    for (int64_t d = -3; d <= 3; ++d) v.push_back(zigzag_decode((uint64_t{1} << k) + static_cast<uint64_t>(d)));
  round_trip<int64_t>(v, GetParam());
  v.push_back(INT64_MAX);
  v.push_back(INT64_MIN);
  v.push_back(0);
  round_trip<int64_t>(v, GetParam());
  for (int w = 1; w <= 8; ++w) {  // the widest value of width w, alone among small ones
    std::vector<int64_t> one(300, 3);
    one[150] = zigzag_decode(w == 8 ? ~uint64_t{0} : (uint64_t{1} << (8 * w)) - 1);
    round_trip<int64_t>(one, GetParam());
  }
}

INSTANTIATE_TEST_SUITE_P(Codec, SectionCodings,
                         ::testing::Values(SectionCoding::kEscaped, SectionCoding::kSparse),
                         [](const auto& info) {
                           return info.param == SectionCoding::kEscaped ? std::string("Escaped") : std::string("Sparse");
                         });

// On i16-like details (5% wide) the escaped coding is no larger than the sparse one, and
// one zstd frame instead of two.
TEST(Codec, EscapedIsNoLargerThanSparse) {
  std::vector<int64_t> v = details(28672, 8000, 0.05, 9);
  std::string esc, sparse;
  encode_section(v.data(), v.size(), 3, &esc, SectionCoding::kEscaped);
  encode_section(v.data(), v.size(), 3, &sparse, SectionCoding::kSparse);
  EXPECT_LE(esc.size(), sparse.size());
  EXPECT_EQ(static_cast<uint8_t>(esc[0]), 0x80 | 2);
  EXPECT_EQ(static_cast<uint8_t>(sparse[0]), 2);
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

TEST_P(SectionCodings, DamagedSectionIsCorruptionNeverACrash) {
  const SectionCoding c = GetParam();
  std::vector<int64_t> v = details(4096, 32767, 0.1, 8);
  std::string coded;
  encode_section(v.data(), v.size(), 3, &coded, c);
  std::vector<int32_t> got(v.size());
  // Every truncation, and a too-narrow V.
  for (size_t cut = 0; cut < coded.size(); cut += 7) {
    size_t pos = 0;
    EXPECT_FALSE(decode_section<int32_t>(coded.substr(0, cut), &pos, v.size(), got.data()).ok()) << cut;
  }
  std::vector<int64_t> wide(v.size(), int64_t{1} << 40);
  std::string w6;
  encode_section(wide.data(), wide.size(), 3, &w6, c);
  size_t pos = 0;
  EXPECT_TRUE(decode_section<int32_t>(w6, &pos, wide.size(), got.data()).IsCorruption());
  // The wrong value count.
  pos = 0;
  EXPECT_TRUE(decode_section<int32_t>(coded, &pos, v.size() - 1, got.data()).IsCorruption());
  // Any one byte changed (outside the zstd frames, whose checks are zstd's): an error or
  // some values, never a crash or a read out of bounds (checked under valgrind).
  for (size_t i = 0; i < coded.size(); ++i) {
    std::string bad = coded;
    bad[i] = static_cast<char>(bad[i] ^ 0x5a);
    pos = 0;
    (void)decode_section<int32_t>(bad, &pos, v.size(), got.data());
  }
}

// An escaped section whose header claims fewer bytes per value than an escaped value
// needs, or whose escape bits run out or are left over, is Corruption.
TEST(Codec, EscapedSectionChecksItsBits) {
  std::vector<int64_t> v = details(4096, 32767, 0.1, 10);
  std::string coded;
  encode_section(v.data(), v.size(), 3, &coded, SectionCoding::kEscaped);
  std::vector<int64_t> got(v.size());
  size_t pos = 0;
  std::string narrow = coded;
  narrow[0] = static_cast<char>(0x80 | 1);  // width 1, yet values above 255
  EXPECT_TRUE(decode_section<int64_t>(narrow, &pos, v.size(), got.data()).IsCorruption());
  // One escape among small values: u = 1000 needs C = 10 classes (L = 246, m = 755, 9
  // extra bits), so the section ends with the varint 2 and those 2 bytes of bits.
  std::vector<int64_t> one(300, 5);
  one[100] = zigzag_decode(1000);
  std::string sec;
  encode_section(one.data(), one.size(), 3, &sec, SectionCoding::kEscaped);
  ASSERT_EQ(static_cast<uint8_t>(sec[1]), 10);
  ASSERT_EQ(static_cast<uint8_t>(sec[sec.size() - 3]), 2);
  std::vector<int64_t> out(one.size());
  pos = 0;
  ASSERT_TRUE(decode_section<int64_t>(sec, &pos, one.size(), out.data()).ok());
  EXPECT_EQ(out, one);
  std::string short_bits = sec;
  short_bits[sec.size() - 3] = 1;  // the 9 bits in 1 byte: they run out
  short_bits.pop_back();
  pos = 0;
  EXPECT_TRUE(decode_section<int64_t>(short_bits, &pos, one.size(), out.data()).IsCorruption());
  std::string extra_bits = sec;
  extra_bits[sec.size() - 3] = 3;  // a byte of bits that no escape reads
  extra_bits.push_back('\0');
  pos = 0;
  EXPECT_TRUE(decode_section<int64_t>(extra_bits, &pos, one.size(), out.data()).IsCorruption());
}

}  // namespace
}  // namespace voltree
