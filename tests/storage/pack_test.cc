// Packs (store format 5): the directory, the parts' checksums, and what a store of packs
// holds against the per-node layout of format 2 (the same volume, the same values).
#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>

#include "storage/import.h"
#include "storage/pack.h"
#include "storage/reconstruct.h"
#include "storage/store.h"
#include "storage_test_util.h"

namespace voltree {
namespace {

std::string bytes_of(int n, char seed) {
  std::string s(static_cast<size_t>(n), '\0');
  for (int i = 0; i < n; ++i) s[static_cast<size_t>(i)] = static_cast<char>(seed + 7 * i);
  return s;
}

struct Member {
  NodeId id;
  std::array<std::string, pack::kParts> parts;
};

std::vector<Member> some_members() {
  std::vector<Member> m;
  // Level 3 nodes of one 4x4x4 cube, in key order; the second has no coefficients (a
  // constant node) and no histogram (derived from its table).
  for (int i = 0; i < 3; ++i) {
    Member x;
    x.id = NodeId::Make(3, 4 + i, 8, 0);
    x.parts = {bytes_of(120, 'r'), bytes_of(30 + i, 'h'), bytes_of(500, 'c'), bytes_of(2000 + i, 'x')};
    if (i == 1) x.parts[pack::kCoefficients].clear(), x.parts[pack::kHistogram].clear();
    m.push_back(x);
  }
  std::sort(m.begin(), m.end(), [](const Member& a, const Member& b) { return a.id < b.id; });
  return m;
}

std::string build(const std::vector<Member>& members) {
  pack::Builder b;
  for (const Member& x : members)
    b.add(x.id, {x.parts[0], x.parts[1], x.parts[2], x.parts[3]});
  return b.finish();
}

TEST(Pack, EveryMemberAndPartIsFoundIntact) {
  const auto members = some_members();
  for (const Member& x : members) EXPECT_EQ(pack::pack_of(x.id), pack::pack_of(members[0].id));
  const std::string v = build(members);
  ASSERT_EQ(pack::check(v.data(), v.size()), pack::Damage::kNone);
  ASSERT_EQ(pack::count(v.data()), members.size());
  for (const Member& x : members) {
    pack::Spans s;
    ASSERT_TRUE(pack::find(v.data(), x.id, &s)) << x.id.ToString();
    for (int k = 0; k < pack::kParts; ++k) {
      const std::string& want = x.parts[static_cast<size_t>(k)];
      if (want.empty()) {
        EXPECT_EQ(s[static_cast<size_t>(k)].length, 0u);
        continue;
      }
      ASSERT_EQ(s[static_cast<size_t>(k)].length, want.size() + 8);
      EXPECT_TRUE(pack::part_intact(v.data(), s[static_cast<size_t>(k)]));
      EXPECT_EQ(v.substr(s[static_cast<size_t>(k)].offset + 8, want.size()), want);
    }
  }
  pack::Spans s;
  EXPECT_FALSE(pack::find(v.data(), NodeId::Make(3, 7, 8, 0), &s)) << "not a member";
}

// Every byte of a pack is covered: flipping any bit is caught by the directory's check or
// by the checksum of the one part it lies in, and by no other part's.
TEST(Pack, EveryFlippedBitIsCaughtByItsOwnPartOnly) {
  const auto members = some_members();
  const std::string v = build(members);
  for (size_t i = 0; i < v.size(); ++i) {
    std::string d = v;
    d[i] = static_cast<char>(d[i] ^ (1 << (i % 8)));
    if (pack::check(d.data(), d.size()) != pack::Damage::kNone) continue;
    int caught = 0;
    for (const Member& x : members) {
      pack::Spans s;
      ASSERT_TRUE(pack::find(d.data(), x.id, &s));
      ASSERT_EQ(pack::check_spans(d.data(), d.size(), s), pack::Damage::kNone);
      for (const pack::Span& p : s) {
        if (p.length == 0) continue;
        const bool inside = i >= p.offset && i < size_t{p.offset} + p.length;
        EXPECT_EQ(pack::part_intact(d.data(), p), !inside) << "byte " << i;
        caught += inside;
      }
    }
    EXPECT_EQ(caught, 1) << "byte " << i << " of " << v.size() << " is in no part, or in two";
  }
}

// 32^3 blocks of any type pack 64 to a value; larger blocks fewer, so that a pack stays
// within 16 MiB raw (and its 32-bit offsets).
TEST(Pack, LargeBlocksPackFewer) {
  EXPECT_EQ(pack::pack_shift_for(32 * 32 * 32 * 4), 6);
  EXPECT_EQ(pack::pack_shift_for(64 * 64 * 64 * 2), 3);
  EXPECT_EQ(pack::pack_shift_for(256 * 256 * 256), 0);
  const NodeId n = NodeId::Make(5, 13, 6, 7);
  EXPECT_EQ(pack::pack_of(n, 6), NodeId::Make(5, 3, 1, 1));
  EXPECT_EQ(pack::pack_of(n, 3), NodeId::Make(5, 6, 3, 3));
  EXPECT_EQ(pack::pack_of(n, 0), n);
}

TEST(Pack, ShortOrGarbageValuesAreDamaged) {
  const std::string v = build(some_members());
  for (size_t keep : {size_t{0}, size_t{8}, size_t{20}, size_t{100}}) {
    EXPECT_NE(pack::check(v.data(), keep), pack::Damage::kNone) << keep;
  }
  // A span past the end (a directory of another size: the checksum matched, the value is
  // shorter) is caught by check_spans before any part is read.
  pack::Spans s;
  const auto members = some_members();
  ASSERT_TRUE(pack::find(v.data(), members.back().id, &s));
  EXPECT_EQ(pack::check_spans(v.data(), v.size() - 1, s), pack::Damage::kSpan);
  std::string big = v;
  const uint32_t count = 1000;
  std::memcpy(big.data() + 8, &count, 4);
  EXPECT_EQ(pack::check(big.data(), big.size()), pack::Damage::kShort);
  // Longer than its directory says (LMDB's size of the value damaged): caught.
  const std::string longer = v + "x";
  EXPECT_EQ(pack::check(longer.data(), longer.size()), pack::Damage::kSize);
}

// The same volume as format 5 (packs) and as format 2 (per-node values, --store-apron):
// every record and every table is the same, the histograms derived from the tables too,
// and every block reconstructs bit-exactly.
TEST(Format5, PacksHoldWhatThePerNodeLayoutHolds) {
  testing::TempDir dir;
  const Dims3 d{70, 45, 38};
  testing::write_file(dir / "v.raw", testing::make_volume(d, DataType::kI16, 5));
  RawOptions raw;
  raw.dims = d;
  raw.dtype = DataType::kI16;
  ImportOptions opt;
  opt.block = {16, 16, 16};
  ASSERT_TRUE(testing::import_file(dir / "v.raw", raw, dir / "p.voltree", opt).ok());
  opt.store_apron = true;
  ASSERT_TRUE(testing::import_file(dir / "v.raw", raw, dir / "o.voltree", opt).ok());
  auto p = Store::Open(dir / "p.voltree");
  auto o = Store::Open(dir / "o.voltree");
  ASSERT_TRUE(p.ok() && o.ok());
  EXPECT_EQ((*p)->meta().format_version, kStoreFormatVersion);
  EXPECT_EQ((*o)->meta().format_version, 2);
  EXPECT_FALSE(std::filesystem::exists(dir / "p.voltree/build.mdb")) << "the scratch file is removed";
  EXPECT_GT((*p)->meta().record_bytes, 0);
  EXPECT_EQ((*p)->meta().pack_shift, 6);
  EXPECT_LT((*p)->meta().table_bytes, (*o)->meta().table_bytes) << "child histograms are not stored";
  int64_t nodes = 0;
  ASSERT_TRUE((*p)->for_each_node([&](NodeId n, const NodeRecord& r) {
                auto r2 = (*o)->node(n);
                EXPECT_TRUE(r2.ok()) << n.ToString();
                if (!r2.ok()) return Status::Ok();
                // The fields before coef_bytes (78 bytes): format 2 also stores the apron.
                EXPECT_EQ(r.Encode().substr(0, 78), r2->Encode().substr(0, 78)) << n.ToString();
                auto h = (*p)->histogram(n), h2 = (*o)->histogram(n);
                EXPECT_TRUE(h.ok() && h2.ok()) << n.ToString();
                if (h.ok() && h2.ok()) {
                  EXPECT_EQ(h->count, h2->count) << n.ToString();
                }
                if (n.level() > 0) {
                  auto t = (*p)->correspondence(n), t2 = (*o)->correspondence(n);
                  EXPECT_TRUE(t.ok() && t2.ok()) << n.ToString();
                  if (t.ok() && t2.ok()) {
                    EXPECT_EQ(zigzag_rle_encode(*t), zigzag_rle_encode(*t2));
                  }
                }
                ++nodes;
                return Status::Ok();
              }).ok());
  EXPECT_EQ(nodes, (*p)->layout().node_count());
  Reconstructor rp(**p), ro(**o);
  std::vector<char> a(rp.block_bytes()), b(ro.block_bytes());
  for (int l = 0; l < (*p)->layout().levels(); ++l) {
    for (NodeId n : (*p)->layout().level_nodes(l)) {
      ASSERT_TRUE(rp.reconstruct(n, a.data()).ok()) << n.ToString();
      ASSERT_TRUE(ro.reconstruct(n, b.data()).ok()) << n.ToString();
      ASSERT_EQ(a, b) << n.ToString();
    }
  }
}

// The container (LMDB's pages, overflow rounding, free pages) is at most 3% of the file.
TEST(Format5, TheContainerIsAtMostThreePercentOfTheCt) {
  const std::string ct = testing::samples_dir() + "/cranium.raw";
  if (!std::filesystem::exists(ct)) GTEST_SKIP() << "run scripts/fetch-samples.sh";
  testing::TempDir dir;
  RawOptions raw;
  raw.dims = {256, 256, 108};
  raw.dtype = DataType::kI16;
  ASSERT_TRUE(testing::import_file(ct, raw, dir / "ct.voltree").ok());
  auto s = Store::Open(dir / "ct.voltree");
  ASSERT_TRUE(s.ok());
  const StoreMeta& m = (*s)->meta();
  const int64_t file = (*s)->file_bytes();
  const int64_t container = file - m.stored_bytes - m.table_bytes - m.record_bytes;
  EXPECT_GE(container, 0);
  EXPECT_LE(container, file * 3 / 100) << "file " << file << ", coefficients " << m.stored_bytes
                                       << ", tables " << m.table_bytes << ", records " << m.record_bytes;
}

}  // namespace
}  // namespace voltree
