// The one size parser and the one WxH parser every command line uses (storage/types.h).
#include <gtest/gtest.h>

#include "storage/types.h"

namespace voltree {
namespace {

TEST(ParseBytes, BinaryUnitsInAnyCase) {
  EXPECT_EQ(parse_bytes("123"), 123u);
  EXPECT_EQ(parse_bytes("0"), 0u);
  EXPECT_EQ(parse_bytes("64K"), 64u << 10);
  EXPECT_EQ(parse_bytes("64k"), 64u << 10);
  EXPECT_EQ(parse_bytes("512M"), 512u << 20);
  EXPECT_EQ(parse_bytes("512m"), 512u << 20);
  EXPECT_EQ(parse_bytes("512MiB"), 512u << 20);
  EXPECT_EQ(parse_bytes("512mb"), 512u << 20);
  EXPECT_EQ(parse_bytes("1G"), 1ull << 30);
  EXPECT_EQ(parse_bytes("1g"), 1ull << 30);
  EXPECT_EQ(parse_bytes("1.5GiB"), 3ull << 29);
  EXPECT_EQ(parse_bytes("2T"), 2ull << 40);
  EXPECT_EQ(parse_bytes("2t"), 2ull << 40);
  EXPECT_EQ(parse_bytes("100B"), 100u);
}

TEST(ParseBytes, RejectsMalformed) {
  for (const char* s : {"", "M", "12Q", "-1G", "1GG", "nan", "inf", "1e30T", " 5", "5 M", "1.5.2G",
                        "0x10"}) {
    EXPECT_FALSE(parse_bytes(s).has_value()) << s;
  }
}

TEST(ParseWxH, PositiveSides) {
  auto s = parse_wxh("512x256");
  ASSERT_TRUE(s);
  EXPECT_EQ(s->w, 512);
  EXPECT_EQ(s->h, 256);
  EXPECT_TRUE(parse_wxh("1X1"));
  EXPECT_TRUE(parse_wxh("16384x16384"));
}

TEST(ParseWxH, RejectsMalformed) {
  for (const char* s : {"", "512", "512x", "x512", "0x10", "10x0", "-5x5", "5x5x5", "16385x1",
                        "99999999999x1", "5 x5", "5x5 "}) {
    EXPECT_FALSE(parse_wxh(s).has_value()) << s;
  }
}

}  // namespace
}  // namespace voltree
