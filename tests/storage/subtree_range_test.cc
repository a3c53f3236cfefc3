// Subtree value ranges (issue 14): NodeRecord::brick_min/max (the brick the Reconstructor
// hands out, apron included) written by the import, subtree_min/max bounding every brick of
// a node's subtree, and ErrorModel's bound for older stores (format 2 and 3 fixtures).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <unordered_map>

#include "storage/errors.h"
#include "storage/reconstruct.h"
#include "storage/store.h"
#include "storage/tf_tables.h"
#include "storage/voxel.h"
#include "storage_test_util.h"

namespace voltree {
namespace {

using testing::TempDir;

struct Range {
  double lo = INFINITY, hi = -INFINITY;
};

// The exact range of every node's reconstructed brick, apron included.
std::unordered_map<uint64_t, Range> brick_ranges(const Store& s) {
  Reconstructor rec(s);
  std::vector<char> buf(rec.block_bytes());
  std::unordered_map<uint64_t, Range> out;
  const Layout& L = s.layout();
  const int64_t n = L.voxels_with_apron();
  for (int level = 0; level < L.levels(); ++level)
    for (NodeId id : L.level_nodes(level)) {
      EXPECT_TRUE(rec.reconstruct(id, buf.data()).ok());
      Range r;
      dispatch_dtype(s.meta().dtype, [&](auto tag) {
        using T = decltype(tag);
        const T* v = reinterpret_cast<const T*>(buf.data());
        for (int64_t k = 0; k < n; ++k) {
          r.lo = std::min(r.lo, to_double(v[k]));
          r.hi = std::max(r.hi, to_double(v[k]));
        }
      });
      out[id.raw()] = r;
    }
  return out;
}

// Every node's subtree range holds the exact brick range of the node and of every
// descendant. Returns how many nodes' ranges are exactly the union (tight).
int64_t expect_bounds(const Store& s, const ErrorModel& m) {
  const auto exact = brick_ranges(s);
  const Layout& L = s.layout();
  std::unordered_map<uint64_t, Range> sub;
  int64_t tight = 0;
  for (int level = L.leaf_level(); level >= 0; --level)
    for (NodeId id : L.level_nodes(level)) {
      Range r = exact.at(id.raw());
      NodeId ch[8];
      for (int k = 0, c = L.children(id, ch); k < c; ++k) {
        r.lo = std::min(r.lo, sub.at(ch[k].raw()).lo);
        r.hi = std::max(r.hi, sub.at(ch[k].raw()).hi);
      }
      sub[id.raw()] = r;
      const int64_t i = m.index_of(id);
      EXPECT_LE(m.subtree_min(i), r.lo) << id.ToString();
      EXPECT_GE(m.subtree_max(i), r.hi) << id.ToString();
      tight += m.subtree_min(i) == r.lo && m.subtree_max(i) == r.hi;
    }
  return tight;
}

TEST(SubtreeRanges, ImportWritesExactBrickAndSubtreeRanges) {
  TempDir dir;
  const Dims3 d{40, 36, 28};
  for (bool store_apron : {false, true}) {
    for (DataType t : {DataType::kI16, DataType::kU8, DataType::kF32}) {
      SCOPED_TRACE(std::string(dtype_name(t)) + (store_apron ? " format 2" : " format 4"));
      ImportOptions o;
      o.block = Dims3{8, 8, 8};
      o.store_apron = store_apron;
      auto s = testing::import_bytes(dir, std::string("v") + dtype_name(t) + (store_apron ? "2" : "4"),
                                     testing::make_volume(d, t, 7), d, t, o);
      ASSERT_TRUE(s.ok()) << s.status().ToString();
      const auto exact = brick_ranges(**s);
      ASSERT_TRUE((*s)->for_each_node([&](NodeId id, const NodeRecord& r) -> Status {
        EXPECT_TRUE(r.has_ranges) << id.ToString();
        EXPECT_EQ(r.brick_min, exact.at(id.raw()).lo) << id.ToString();
        EXPECT_EQ(r.brick_max, exact.at(id.raw()).hi) << id.ToString();
        EXPECT_LE(r.brick_min, r.min);
        EXPECT_GE(r.brick_max, r.max);
        return Status::Ok();
      }).ok());
      auto m = ErrorModel::Load(**s);
      ASSERT_TRUE(m.ok()) << m.status().ToString();
      EXPECT_TRUE(m->exact_ranges());
      EXPECT_EQ(expect_bounds(**s, *m), m->node_count());  // exact: the union itself
    }
  }
}

TEST(SubtreeRanges, RecordExtensionRoundTripsAndVersion1RecordsStillDecode) {
  NodeRecord r;
  r.min = -3;
  r.max = 9;
  r.coef_bytes = 17;
  const std::string v1 = r.Encode();  // no ranges: the version-1 bytes
  r.has_ranges = true;
  r.brick_min = -5;
  r.brick_max = 11;
  r.subtree_min = -6;
  r.subtree_max = 40;
  const std::string v2 = r.Encode();
  EXPECT_EQ(v2.size(), v1.size() + 32);
  EXPECT_EQ(v2.substr(0, v1.size()), v1);  // an older reader sees the same fields
  NodeRecord a, b;
  ASSERT_TRUE(NodeRecord::Decode(v1, &a).ok());
  EXPECT_FALSE(a.has_ranges);
  EXPECT_EQ(a.coef_bytes, 17u);
  ASSERT_TRUE(NodeRecord::Decode(v2, &b).ok());
  EXPECT_TRUE(b.has_ranges);
  EXPECT_EQ(b.brick_min, -5);
  EXPECT_EQ(b.subtree_max, 40);
  EXPECT_FALSE(NodeRecord::Decode(v2.substr(0, v2.size() - 3), &b).ok());
}

// Stores written before the extension: the bound is computed at load from min/max.
TEST(SubtreeRanges, OlderStoresGetABoundAtLoad) {
  const std::string data = std::string(VOLTREE_SOURCE_DIR) + "/tests/data";
  for (const char* name : {"ct_crop_format2.voltree", "wide_format3.voltree"}) {
    SCOPED_TRACE(name);
    TempDir dir;
    std::filesystem::create_directories(dir / name);
    std::filesystem::copy_file(data + "/" + name + "/data.mdb", dir / name + "/data.mdb");
    auto s = Store::Open(dir / name);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    auto rec = (*s)->node((*s)->layout().root());
    ASSERT_TRUE(rec.ok());
    EXPECT_FALSE(rec->has_ranges);
    auto m = ErrorModel::Load(**s);
    ASSERT_TRUE(m.ok()) << m.status().ToString();
    EXPECT_FALSE(m->exact_ranges());
    expect_bounds(**s, *m);
  }
}

// The one emptiness rule (TfTables::transparent) against the sampled table.
TEST(SubtreeRanges, TfTablesTransparentMatchesTheTable) {
  auto tf = TransferFunction::FromPoints({{0, 1, 1, 1}, {1000, 1, 1, 1}},
                                         {{0, 0, 0.5, 0}, {600, 0, 0.5, 0}, {601, 1, 0.5, 0},
                                          {1000, 1, 0.5, 0}});
  ASSERT_TRUE(tf.ok()) << tf.status().ToString();
  const TfTables t = TfTables::Build(*tf, 1001);  // one entry per unit
  EXPECT_EQ(t.entries(), 1001);
  EXPECT_TRUE(t.transparent(-50, 599));
  EXPECT_TRUE(t.transparent(100, 100));
  EXPECT_TRUE(t.transparent(599.5, 600));     // entries 599, 600: both 0
  EXPECT_FALSE(t.transparent(600.5, 600.5));  // interpolates towards entry 601
  EXPECT_FALSE(t.transparent(0, 601));
  EXPECT_FALSE(t.transparent(2000, 3000));  // clamps to the last entry: opaque
  EXPECT_FALSE(t.transparent(NAN, NAN));
  EXPECT_EQ(t.sample(601).a, 1.0f);
  EXPECT_EQ(t.sample(-10).a, 0.0f);
}

}  // namespace
}  // namespace voltree
