// Reconstruction with the apron: every node's voxels, apron included, against the level's
// canonical voxels (layout.h: the tile grown by one voxel, clamped to the valid extent).
// The interiors come from the lossless round trip (import_test.cc); these tests check the
// apron, which the store does not hold (format 3) and the Reconstructor assembles from the
// neighbours, and that a format-2 store (apron stored) still reads.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cstring>
#include <filesystem>
#include <thread>

#include "storage/block_source.h"
#include "storage/reconstruct.h"
#include "tests/storage/storage_test_util.h"

namespace voltree {
namespace {
using testing::TempDir;

// Level `level`'s valid voxels, dense, from each node's interior as reconstruct() returns it.
std::vector<char> level_voxels(const Store& s, const Reconstructor& rec, int level) {
  const Layout& L = s.layout();
  const size_t ts = dtype_size(s.meta().dtype);
  const Dims3 d = L.level_dims(level), b = L.block();
  std::vector<char> out(static_cast<size_t>(d.count()) * ts), blk(rec.block_bytes());
  for (NodeId n : L.level_nodes(level)) {
    EXPECT_TRUE(rec.reconstruct(n, blk.data()).ok()) << n.ToString();
    const Box3 t = L.valid_tile(n);
    for (int64_t z = t.lo.z; z < t.hi.z; ++z)
      for (int64_t y = t.lo.y; y < t.hi.y; ++y)
        std::memcpy(out.data() + ((z * d.y + y) * d.x + t.lo.x) * ts,
                    blk.data() + apron_index(b, 0, y - t.lo.y, z - t.lo.z) * ts, (t.hi.x - t.lo.x) * ts);
  }
  return out;
}

// Counts the voxels of every node at every level (apron included) that differ from the
// level's canonical voxel at the clamped position. `from_parent` picks the path: the
// daemon's (each node from its parent's block) or the chain from the root.
int64_t apron_mismatches(const Store& s, bool from_parent, int64_t* checked) {
  const Layout& L = s.layout();
  const size_t ts = dtype_size(s.meta().dtype);
  const Dims3 b = L.block();
  Reconstructor rec(s);
  int64_t bad = 0;
  std::vector<char> parent(rec.block_bytes()), blk(rec.block_bytes());
  for (int level = 0; level < L.levels(); ++level) {
    const std::vector<char> want = level_voxels(s, rec, level);
    const Dims3 d = L.level_dims(level);
    for (NodeId n : L.level_nodes(level)) {
      if (from_parent && level > 0) {
        EXPECT_TRUE(rec.reconstruct(L.parent(n), parent.data()).ok());
        EXPECT_TRUE(rec.from_parent(n, parent.data(), blk.data()).ok()) << n.ToString();
      } else {
        EXPECT_TRUE(rec.reconstruct(n, blk.data()).ok()) << n.ToString();
      }
      const Box3 t = L.tile(n);
      for (int64_t z = -1; z <= b.z; ++z)
        for (int64_t y = -1; y <= b.y; ++y)
          for (int64_t x = -1; x <= b.x; ++x) {
            const int64_t qx = std::clamp<int64_t>(t.lo.x + x, 0, d.x - 1);
            const int64_t qy = std::clamp<int64_t>(t.lo.y + y, 0, d.y - 1);
            const int64_t qz = std::clamp<int64_t>(t.lo.z + z, 0, d.z - 1);
            const char* w = want.data() + ((qz * d.y + qy) * d.x + qx) * ts;
            const char* got = blk.data() + apron_index(b, x, y, z) * ts;
            ++*checked;
            if (std::memcmp(w, got, ts) != 0) ++bad;
          }
    }
  }
  return bad;
}

using Case = testing::VolumeCase;

class Apron : public ::testing::TestWithParam<Case> {};

TEST_P(Apron, IsTheNeighboursCanonicalVoxelsAtEveryLevel) {
  const Case c = GetParam();
  TempDir dir;
  std::vector<char> bytes;
  auto s = testing::import_case(dir, c, 23, &bytes);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  // The leaves' interiors are the input (so `want` below is the truth at the leaf level).
  Reconstructor rec(**s);
  EXPECT_EQ(level_voxels(**s, rec, (*s)->layout().leaf_level()), bytes);
  for (bool from_parent : {false, true}) {
    int64_t checked = 0;
    EXPECT_EQ(apron_mismatches(**s, from_parent, &checked), 0) << (from_parent ? "from_parent" : "chain");
    EXPECT_GT(checked, (*s)->layout().node_count() * (*s)->layout().voxels_per_block());
  }
}

INSTANTIATE_TEST_SUITE_P(
    Types, Apron,
    ::testing::Values(Case{DataType::kU8, {37, 21, 19}, {8, 8, 8}},      // constant slab: empty nodes
                      Case{DataType::kU16, {33, 40, 17}, {8, 8, 8}},
                      Case{DataType::kI16, {70, 33, 45}, {16, 8, 32}},   // non-cubic blocks
                      Case{DataType::kF32, {29, 31, 23}, {8, 8, 8}},
                      Case{DataType::kU8, {5, 3, 2}, {8, 8, 8}}),      // one block, all clamped
    [](const ::testing::TestParamInfo<Case>& i) {
      return std::string(dtype_name(i.param.type)) + "_" + std::to_string(i.param.dims.x) + "x" +
             std::to_string(i.param.dims.y) + "x" + std::to_string(i.param.dims.z);
    });

// A small cap on the neighbour cache still gives the same voxels (entries are evicted
// while a block's apron is being assembled).
TEST(Apron, TinyNeighbourCacheGivesTheSameVoxels) {
  TempDir dir;
  std::vector<char> bytes;
  auto s = testing::import_case(dir, {DataType::kI16, {45, 38, 29}, {8, 8, 8}}, 5, &bytes);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  Reconstructor big(**s), tiny(**s, /*neighbour_cache_bytes=*/1);
  std::vector<char> a(big.block_bytes()), t(big.block_bytes());
  const Layout& L = (*s)->layout();
  for (NodeId n : L.level_nodes(L.leaf_level())) {
    ASSERT_TRUE(big.reconstruct(n, a.data()).ok());
    ASSERT_TRUE(tiny.reconstruct(n, t.data()).ok());
    ASSERT_EQ(a, t) << n.ToString();
  }
}

// Threads sharing one Reconstructor (the daemon's workers) get the same blocks as one
// thread, with the cache shared, and with no cache at all; nothing deadlocks while they wait
// for the neighbours another thread is rebuilding.
TEST(Apron, ThreadsSharingAReconstructorGetTheSameBlocks) {
  TempDir dir;
  std::vector<char> bytes;
  auto s = testing::import_case(dir, {DataType::kU16, {61, 47, 39}, {8, 8, 8}}, 4, &bytes);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  const Layout& L = (*s)->layout();
  std::vector<NodeId> all;
  for (int level = 0; level < L.levels(); ++level)
    for (NodeId n : L.level_nodes(level)) all.push_back(n);
  Reconstructor one(**s);
  std::vector<std::vector<char>> want(all.size(), std::vector<char>(one.block_bytes()));
  for (size_t i = 0; i < all.size(); ++i) ASSERT_TRUE(one.reconstruct(all[i], want[i].data()).ok());
  for (size_t cache : {Reconstructor::kDefaultNeighbourCacheBytes, size_t{0}}) {
    Reconstructor shared(**s, cache);
    std::vector<std::vector<char>> got(all.size(), std::vector<char>(one.block_bytes()));
    std::atomic<size_t> next{0};
    std::atomic<int> failures{0};
    std::vector<std::thread> threads;
    for (int t = 0; t < 4; ++t)
      threads.emplace_back([&] {
        // Interleaved: neighbouring blocks go to different threads at the same time.
        for (size_t i; (i = next.fetch_add(1)) < all.size();)
          if (!shared.reconstruct(all[i], got[i].data()).ok()) ++failures;
      });
    for (auto& t : threads) t.join();
    EXPECT_EQ(failures.load(), 0);
    for (size_t i = 0; i < all.size(); ++i) ASSERT_EQ(got[i], want[i]) << all[i].ToString() << " cache " << cache;
  }
}

// i16 nodes whose values span at most 8191 are lifted in 16-bit lanes. A checkerboard
// of the two extremes gives the largest details (|HHH| = 4 x span): bit-exact at the bound,
// and past it (where the decoder lifts in 32 bits).
TEST(Apron, NarrowLiftingIsExactAtItsBound) {
  for (int span : {8191, 8192, 65535}) {
    TempDir dir;
    const Dims3 dims{40, 24, 20};
    std::vector<char> bytes(static_cast<size_t>(dims.count()) * 2);
    int16_t* v = reinterpret_cast<int16_t*>(bytes.data());
    const int lo = -32768 + (65535 - span) / 2;
    uint32_t rng = 12345;
    for (int64_t z = 0; z < dims.z; ++z)
      for (int64_t y = 0; y < dims.y; ++y)
        for (int64_t x = 0; x < dims.x; ++x) {
          rng = rng * 1664525u + 1013904223u;
          const bool odd = (x + y + z) % 2;
          // Mostly the checkerboard of the extremes, some voxels anywhere in the span.
          const int val = (rng >> 28) == 0 ? lo + static_cast<int>((rng >> 8) % static_cast<uint32_t>(span + 1))
                                           : (odd ? lo + span : lo);
          v[(z * dims.y + y) * dims.x + x] = static_cast<int16_t>(val);
        }
    ImportOptions opt;
    opt.block = Dims3{8, 8, 8};
    auto s = testing::import_bytes(dir, "v", bytes, dims, DataType::kI16, opt);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    Reconstructor rec(**s);
    EXPECT_EQ(level_voxels(**s, rec, (*s)->layout().leaf_level()), bytes) << "span " << span;
    int64_t checked = 0;
    EXPECT_EQ(apron_mismatches(**s, true, &checked), 0) << "span " << span;
  }
}

// --store-apron writes format 2 (the apron beside the coefficients). Its blocks, apron
// included, are the same bytes as format 3's, which assembles the apron.
TEST(Apron, StoredApronGivesTheSameBlocks) {
  for (DataType t : {DataType::kU8, DataType::kI16, DataType::kF32}) {
    TempDir dir;
    const Dims3 dims{37, 29, 21};
    const auto bytes = testing::make_volume(dims, t, 9);
    ImportOptions opt;
    opt.block = Dims3{8, 8, 8};
    auto f3 = testing::import_bytes(dir, "f3", bytes, dims, t, opt);
    opt.store_apron = true;
    auto f2 = testing::import_bytes(dir, "f2", bytes, dims, t, opt);
    ASSERT_TRUE(f3.ok() && f2.ok());
    EXPECT_EQ((*f3)->meta().format_version, kStoreFormatVersion);
    EXPECT_EQ((*f2)->meta().format_version, 2);
    EXPECT_EQ((*f3)->meta().apron_bytes, 0);
    EXPECT_GT((*f2)->meta().apron_bytes, 0);
    EXPECT_GT((*f2)->meta().stored_bytes, (*f3)->meta().stored_bytes);
    // Format 3 counts a node constant when its interior is; format 2 only with its apron.
    EXPECT_GE((*f3)->meta().empty_nodes, (*f2)->meta().empty_nodes);
    EXPECT_GT((*f3)->meta().empty_nodes, 0);
    Reconstructor r3(**f3), r2(**f2);
    std::vector<char> a(r3.block_bytes()), b(r2.block_bytes());
    const Layout& L = (*f3)->layout();
    for (int level = 0; level < L.levels(); ++level)
      for (NodeId n : L.level_nodes(level)) {
        ASSERT_TRUE(r3.reconstruct(n, a.data()).ok());
        ASSERT_TRUE(r2.reconstruct(n, b.data()).ok());
        ASSERT_EQ(a, b) << dtype_name(t) << " " << n.ToString();
      }
    int64_t checked = 0;
    EXPECT_EQ(apron_mismatches(**f2, true, &checked), 0);
  }
}

// A store written by the format-2 import (apron stored beside the coefficients; a crop of
// the CT head, 40x37x19 i16, 8^3 blocks, tests/data/) reads bit-exactly, apron included.
const std::string kTestData = std::string(VOLTREE_SOURCE_DIR) + "/tests/data";

// A store kept in tests/data (its data.mdb only), opened from a copy in dir.
Result<std::unique_ptr<Store>> open_fixture(const TempDir& dir, const std::string& name) {
  std::filesystem::create_directories(dir / name);
  std::filesystem::copy_file(kTestData + "/" + name + "/data.mdb", dir / name + "/data.mdb");
  return Store::Open(dir / name);
}

TEST(Apron, Format2StoreStillReads) {
  const std::string& data = kTestData;
  TempDir dir;
  auto s = open_fixture(dir, "ct_crop_format2.voltree");
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_EQ((*s)->meta().dims, (Dims3{40, 37, 19}));
  EXPECT_GT((*s)->meta().apron_bytes, 0);
  Reconstructor rec(**s);
  EXPECT_EQ(level_voxels(**s, rec, (*s)->layout().leaf_level()),
            testing::read_file(data + "/ct_crop_40x37x19_i16.raw"));
  int64_t checked = 0;
  EXPECT_EQ(apron_mismatches(**s, true, &checked), 0);
}

// A store written by the format-3 import (sparse sections: the wide values' high bytes in a
// second zstd frame; 24x20x18 i16 of smooth waves, noise bands and extremes, so that every
// node has values of 2 and 3 bytes; 8^3 blocks; tests/data/) reads bit-exactly.
TEST(Apron, Format3StoreStillReads) {
  const std::string& data = kTestData;
  TempDir dir;
  auto s = open_fixture(dir, "wide_format3.voltree");
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_EQ((*s)->meta().format_version, 3);
  EXPECT_EQ((*s)->meta().dims, (Dims3{24, 20, 18}));
  Reconstructor rec(**s);
  const std::vector<char> raw = testing::read_file(data + "/wide_24x20x18_i16.raw");
  EXPECT_EQ(level_voxels(**s, rec, (*s)->layout().leaf_level()), raw);
  int64_t checked = 0;
  EXPECT_EQ(apron_mismatches(**s, false, &checked), 0);
  // The same volume imported now (escaped sections) gives the same blocks at every level.
  auto f4 = testing::import_bytes(dir, "f4", raw, Dims3{24, 20, 18}, DataType::kI16, [] {
    ImportOptions o;
    o.block = Dims3{8, 8, 8};
    return o;
  }());
  ASSERT_TRUE(f4.ok()) << f4.status().ToString();
  EXPECT_EQ((*f4)->meta().format_version, kStoreFormatVersion);
  Reconstructor rec4(**f4);
  std::vector<char> a(rec.block_bytes()), b(rec.block_bytes());
  for (int level = 0; level < (*s)->layout().levels(); ++level)
    for (NodeId n : (*s)->layout().level_nodes(level)) {
      ASSERT_TRUE(rec.reconstruct(n, a.data()).ok());
      ASSERT_TRUE(rec4.reconstruct(n, b.data()).ok());
      ASSERT_EQ(a, b) << n.ToString();
    }
}

}  // namespace
}  // namespace voltree
