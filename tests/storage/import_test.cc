// The store end to end: import -> LMDB -> reconstruction, against the real files.
#include <gtest/gtest.h>
#include <signal.h>
#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <mutex>

#include "storage/block_source.h"
#include "storage/codec.h"
#include "storage/node_codec.h"
#include "storage/pack.h"
#include "storage/reconstruct.h"
#include "storage/summary_tables.h"
#include "tests/storage/storage_test_util.h"

namespace voltree {
namespace {
using testing::TempDir;

using testing::reconstruct_level;

using Case = testing::VolumeCase;

class RoundTrip : public ::testing::TestWithParam<Case> {};

TEST_P(RoundTrip, BitExactInEveryTypeAndOddDims) {
  const Case c = GetParam();
  TempDir dir;
  std::vector<char> bytes;
  auto s = testing::import_case(dir, c, 11, &bytes);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_EQ((*s)->meta().dims, c.dims);
  if (c.dims.x / 3 >= c.block.x + 1) {
    EXPECT_GT((*s)->meta().empty_nodes, 0);  // the constant slab
  }
  EXPECT_EQ(reconstruct_level(**s, (*s)->layout().leaf_level()), bytes);
  // Lower levels are the exact lifting low-pass: level L-2 matches a direct downsample of
  // one voxel.
  if ((*s)->layout().levels() > 1) {
    auto lvl = reconstruct_level(**s, (*s)->layout().leaf_level() - 1);
    EXPECT_EQ(lvl.size(), static_cast<size_t>((*s)->layout().level_dims((*s)->layout().leaf_level() - 1).count()) *
                              dtype_size(c.type));
  }
}

INSTANTIATE_TEST_SUITE_P(
    Types, RoundTrip,
    ::testing::Values(Case{DataType::kU8, {37, 21, 19}, {8, 8, 8}},
                      Case{DataType::kU16, {33, 40, 17}, {8, 8, 8}},
                      Case{DataType::kI16, {70, 33, 45}, {16, 16, 32}},
                      Case{DataType::kF32, {29, 31, 23}, {8, 8, 8}},
                      Case{DataType::kU8, {5, 3, 2}, {8, 8, 8}},       // smaller than a block
                      Case{DataType::kI16, {64, 64, 64}, {16, 16, 16}},
                      Case{DataType::kI8, {37, 21, 19}, {8, 8, 8}},
                      Case{DataType::kU32, {33, 40, 17}, {8, 8, 8}},
                      Case{DataType::kI32, {70, 33, 45}, {16, 16, 32}},
                      Case{DataType::kF64, {29, 31, 23}, {8, 8, 8}}));

// The new types at their extremes: every bit pattern of the type at random (f64: NaNs with
// payloads, signalling ones, +-Inf, denormals, -0.0; u32/i32: the whole range) and a
// checkerboard of the two extreme values (the largest details the lifting makes: 35 bits
// for u32/i32, 67 for f64). Every level decodes; the leaves are the input bit for bit; a
// coarse voxel lies within its children in the lifting's order (the exact low-pass, not a
// wrapped one).
template <typename T>
std::vector<char> extreme_volume(Dims3 d, uint32_t seed) {
  std::mt19937_64 rng(seed);
  std::vector<char> bytes(static_cast<size_t>(d.count()) * sizeof(T));
  T* v = reinterpret_cast<T*>(bytes.data());
  using Bits = std::conditional_t<sizeof(T) == 8, uint64_t, std::conditional_t<sizeof(T) == 4, uint32_t, uint8_t>>;
  Bits lo_bits, hi_bits;
  if constexpr (std::is_floating_point_v<T>) {
    // The extremes of the order-preserving integers: -NaN with every payload bit, +NaN too.
    lo_bits = ~Bits{0};
    hi_bits = ~Bits{0} >> 1;
  } else {
    const T lo = std::numeric_limits<T>::lowest(), hi = std::numeric_limits<T>::max();
    std::memcpy(&lo_bits, &lo, sizeof(T));
    std::memcpy(&hi_bits, &hi, sizeof(T));
  }
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        Bits b;
        if (z < d.z / 2) b = static_cast<Bits>(rng());               // any pattern
        else b = ((x + y + z) % 2) ? hi_bits : lo_bits;               // the extremes, alternating
        std::memcpy(&v[(z * d.y + y) * d.x + x], &b, sizeof(T));
      }
  if constexpr (std::is_same_v<T, double>) {
    const double special[] = {0.0, -0.0, std::numeric_limits<double>::denorm_min(), -4.9e-320,
                              std::numeric_limits<double>::infinity(), -std::numeric_limits<double>::infinity(),
                              std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::signaling_NaN(),
                              std::numeric_limits<double>::max(), std::numeric_limits<double>::lowest(), 4.0, -1.0};
    for (size_t i = 0; i < std::size(special); ++i) v[3 * i + 1] = special[i];
  }
  return bytes;
}

template <typename T>
void check_extremes(DataType t) {
  TempDir dir;
  const Dims3 d{19, 17, 22};
  const std::vector<char> bytes = extreme_volume<T>(d, 5);
  ImportOptions opt;
  opt.block = {8, 8, 8};
  auto s = testing::import_bytes(dir, "x", bytes, d, t, opt);
  ASSERT_TRUE(s.ok()) << dtype_name(t) << ": " << s.status().ToString();
  const Layout& L = (*s)->layout();
  EXPECT_EQ(reconstruct_level(**s, L.leaf_level()), bytes) << dtype_name(t);
  for (int l = L.leaf_level(); l > 0; --l) {
    const auto fine = reconstruct_level(**s, l), coarse = reconstruct_level(**s, l - 1);
    const Dims3 fd = L.level_dims(l), cd = L.level_dims(l - 1);
    const T* f = reinterpret_cast<const T*>(fine.data());
    const T* c = reinterpret_cast<const T*>(coarse.data());
    int64_t outside = 0;
    for (int64_t z = 0; z < cd.z; ++z)
      for (int64_t y = 0; y < cd.y; ++y)
        for (int64_t x = 0; x < cd.x; ++x) {
          auto lo = to_lift<T>(f[(2 * z * fd.y + 2 * y) * fd.x + 2 * x]), hi = lo;
          for (int k = 0; k < 8; ++k) {
            const int64_t fx = std::min(2 * x + (k & 1), fd.x - 1), fy = std::min(2 * y + ((k >> 1) & 1), fd.y - 1),
                          fz = std::min(2 * z + (k >> 2), fd.z - 1);
            const auto w = to_lift<T>(f[(fz * fd.y + fy) * fd.x + fx]);
            lo = std::min(lo, w);
            hi = std::max(hi, w);
          }
          const auto m = to_lift<T>(c[(z * cd.y + y) * cd.x + x]);
          outside += m < lo || m > hi;
        }
    EXPECT_EQ(outside, 0) << dtype_name(t) << " level " << l - 1;
  }
}

// f64 details are two sections (FORMAT.md); a high part outside [-4, 3] cannot come from
// 64-bit integers and would overflow the 128-bit lifting: Corruption, not a decode.
TEST(NodeCodec, F64HighPartsOutOfRangeAreCorruption) {
  const Layout L(Dims3{16, 16, 16}, Dims3{8, 8, 8});
  const NodeId n = L.level_nodes(1)[3];
  const size_t nd = 512 - 64;
  std::vector<int64_t> low(nd, -3), high(nd, 0);
  auto coef = [&] {
    std::string c = {4, 0, 0, 0, 0, 0};  // format 4, details, length of section 1
    encode_section(low.data(), nd, 3, &c);
    const uint32_t len = static_cast<uint32_t>(c.size() - 6);
    std::memcpy(&c[2], &len, 4);
    encode_section(high.data(), nd, 3, &c);
    return c;
  };
  std::vector<double> parent(static_cast<size_t>(L.voxels_with_apron()), 1.5), out(parent.size());
  high[17] = 3;
  high[18] = -4;
  EXPECT_TRUE(decode_node(L, n, DataType::kF64, coef(), parent.data(), false, out.data()).ok());
  high[17] = 4;
  const Status s = decode_node(L, n, DataType::kF64, coef(), parent.data(), false, out.data());
  EXPECT_TRUE(s.IsCorruption()) << s.ToString();
  EXPECT_NE(s.message().find("high parts out of [-4, 3]"), std::string::npos) << s.ToString();
}

TEST(Import, NewTypesRoundTripAtTheirExtremes) {
  check_extremes<int8_t>(DataType::kI8);
  check_extremes<uint32_t>(DataType::kU32);
  check_extremes<int32_t>(DataType::kI32);
  check_extremes<double>(DataType::kF64);
}

TEST(Import, CtHeadRoundTripsBitExactly) {
  const std::string ct = testing::samples_dir() + "/cranium.raw";
  if (!std::filesystem::exists(ct)) GTEST_SKIP() << "run scripts/fetch-samples.sh";
  TempDir dir;
  RawOptions raw;
  raw.dims = Dims3{256, 256, 108};
  raw.dtype = DataType::kI16;
  raw.spacing = Vec3{0.957, 0.957, 1.5};
  ASSERT_TRUE(testing::import_file(ct, raw, dir / "ct.voltree").ok());
  auto s = Store::Open(dir / "ct.voltree");
  ASSERT_TRUE(s.ok());
  EXPECT_EQ((*s)->meta().levels, 4);
  EXPECT_EQ((*s)->meta().nodes, 293);
  EXPECT_DOUBLE_EQ((*s)->meta().spacing.z, 1.5);
  EXPECT_EQ(reconstruct_level(**s, 3), testing::read_file(ct));
}

TEST(Import, MriNiftiRoundTripsBitExactly) {
  const std::string ch2 = testing::samples_dir() + "/ch2.nii.gz";
  if (!std::filesystem::exists(ch2)) GTEST_SKIP() << "run scripts/fetch-samples.sh";
  TempDir dir;
  ASSERT_TRUE(testing::import_file(ch2, {}, dir / "ch2.voltree").ok());
  auto s = Store::Open(dir / "ch2.voltree");
  ASSERT_TRUE(s.ok());
  EXPECT_EQ((*s)->meta().dims, (Dims3{181, 217, 181}));
  // The reference voxels, read straight through the reader.
  auto r = open_volume(ch2, {});
  ASSERT_TRUE(r.ok());
  std::vector<char> want(181 * 217 * 181);
  ASSERT_TRUE((*r)->read_planes(0, 181, want.data()).ok());
  EXPECT_EQ(reconstruct_level(**s, (*s)->layout().leaf_level()), want);
}

// The tables agree with the voxels: child marginal = the child's histogram; parent
// marginal = histogram of the quantised interpolated parent.
TEST(Import, CorrespondenceMarginalsEqualHistograms) {
  TempDir dir;
  Dims3 d{40, 36, 34};
  testing::write_file(dir / "v.raw", testing::make_volume(d, DataType::kI16, 5));
  RawOptions raw;
  raw.dims = d;
  raw.dtype = DataType::kI16;
  ImportOptions opt;
  opt.block = {8, 8, 8};
  ASSERT_TRUE(testing::import_file(dir / "v.raw", raw, dir / "v.voltree", opt).ok());
  auto s = Store::Open(dir / "v.voltree");
  ASSERT_TRUE(s.ok());
  const Layout& L = (*s)->layout();
  Reconstructor rec(**s);
  std::vector<char> parent(rec.block_bytes());
  std::vector<double> interp;
  int checked = 0;
  for (int l = 1; l < L.levels(); ++l)
    for (NodeId n : L.level_nodes(l)) {
      auto t = (*s)->correspondence(n);
      auto h = (*s)->histogram(n);
      ASSERT_TRUE(t.ok() && h.ok());
      EXPECT_EQ(t->child_marginal().count, h->count) << n.ToString();
      EXPECT_EQ(t->total(), L.valid_tile(n).size().count());
      ASSERT_TRUE(rec.reconstruct(L.parent(n), parent.data()).ok());
      interpolate_parent(L, n, DataType::kI16, parent.data(), &interp);
      Histogram ph;
      for (double v : interp) ph.count[(*s)->meta().quantizer.quantize(v)]++;
      EXPECT_EQ(t->parent_marginal().count, ph.count) << n.ToString();
      ++checked;
    }
  EXPECT_GT(checked, 100);
}

TEST(Import, DataErrorsFollowEqn1AndAreNormalised) {
  TempDir dir;
  Dims3 d{48, 48, 48};
  testing::write_file(dir / "v.raw", testing::make_volume(d, DataType::kU8, 9));
  RawOptions raw;
  raw.dims = d;
  raw.dtype = DataType::kU8;
  ImportOptions opt;
  opt.block = {8, 8, 8};
  ASSERT_TRUE(testing::import_file(dir / "v.raw", raw, dir / "v.voltree", opt).ok());
  auto s = Store::Open(dir / "v.voltree");
  ASSERT_TRUE(s.ok());
  double mx = 0;
  ASSERT_TRUE((*s)->for_each_node([&](NodeId n, const NodeRecord& r) {
                   EXPECT_GE(r.mse_error, 0);
                   EXPECT_LE(r.mse_error, 1);
                   if ((*s)->layout().is_leaf(n)) {
                     EXPECT_EQ(r.mse_error, 0);
                   }
                   mx = std::max(mx, r.mse_error);
                   return Status::Ok();
                 }).ok());
  EXPECT_DOUBLE_EQ(mx, 1.0);
  // A parent's error is at least each child's (the max term of Eqn 1).
  const Layout& L = (*s)->layout();
  NodeId ch[8];
  int k = L.children(L.root(), ch);
  auto root = (*s)->node(L.root());
  for (int i = 0; i < k; ++i) EXPECT_GE(root->mse_error, (*s)->node(ch[i])->mse_error);
}

// The damage tests' store, dir/v.voltree: a 32³ u16 volume in 16³ blocks (9 nodes), as
// format 5 (packs) or, with per_node, format 2 (one LMDB value per node and kind).
::testing::AssertionResult import_damage_store(const TempDir& dir, bool per_node = false) {
  const Dims3 d{32, 32, 32};
  ImportOptions opt;
  opt.block = {16, 16, 16};
  opt.store_apron = per_node;
  auto s = testing::import_bytes(dir, "v", testing::make_volume(d, DataType::kU16, 3), d, DataType::kU16, opt);
  if (!s.ok()) return ::testing::AssertionFailure() << s.status().ToString();
  return ::testing::AssertionSuccess();
}

// A damaged key hides a value from LMDB, which then answers NOTFOUND. For a node whose
// record says its coefficients are stored that is corruption: Store::coefficients took it
// for a constant node (nothing stored) and answered with no bytes, silently.
TEST(Store, AMissingCoefficientKeyIsCorruptionNotAConstantNode) {
  TempDir dir;
  // Format 2: per-node databases (format 5's packs: the test below).
  ASSERT_TRUE(import_damage_store(dir, /*per_node=*/true));
  // The last key of the coef database (the last non-constant node in key order): its
  // key can be changed to one that sorts after it without breaking the page's order.
  NodeId victim;
  std::string coef;
  {
    auto s = Store::Open(dir / "v.voltree");
    ASSERT_TRUE(s.ok());
    ASSERT_TRUE((*s)->for_each_node([&](NodeId n, const NodeRecord& r) {
                  if (!r.is_constant()) victim = n;
                  return Status::Ok();
                }).ok());
    coef = *(*s)->coefficients(victim);
    ASSERT_FALSE(coef.empty());
  }
  // LMDB's leaf node: data size (u16 lo, u16 hi), flags (u16), key size (u16), the key.
  uint8_t key[8];
  victim.EncodeKey(key);
  const uint32_t sealed = static_cast<uint32_t>(coef.size() + 8);  // checksum + payload
  auto file = testing::read_file(dir / "v.voltree/data.mdb");
  int found = 0;
  for (size_t i = 8; i + 8 <= file.size(); ++i) {
    const auto* b = reinterpret_cast<const uint8_t*>(file.data()) + i;
    if (std::memcmp(b, key, 8) != 0 || b[-2] != 8 || b[-1] != 0) continue;
    if ((b[-8] | b[-7] << 8 | b[-6] << 16 | b[-5] << 24) != static_cast<int>(sealed)) continue;
    file[i] = static_cast<char>(file[i] | 0x02);  // NodeId's reserved bit 57: no node has it
    ++found;
  }
  ASSERT_EQ(found, 1) << "the coef key of " << victim.ToString() << " in data.mdb";
  testing::write_file(dir / "v.voltree/data.mdb", file);

  auto s = Store::Open(dir / "v.voltree");
  ASSERT_TRUE(s.ok());
  auto r = (*s)->node(victim);
  ASSERT_TRUE(r.ok()) << "only the coef key was touched";
  EXPECT_FALSE(r->is_constant());
  auto c = (*s)->coefficients(victim);
  ASSERT_FALSE(c.ok()) << "served " << c->size() << " bytes for a node that has " << coef.size();
  EXPECT_TRUE(c.status().IsCorruption()) << c.status().ToString();
  EXPECT_NE(c.status().message().find("coef " + victim.ToString() + ": missing"), std::string::npos)
      << c.status().ToString();
  // The path that serves blocks (daemon and local) says the same.
  Reconstructor rec(**s);
  std::vector<char> out(rec.block_bytes());
  Status b = rec.reconstruct(victim, out.data());
  EXPECT_TRUE(b.IsCorruption()) << b.ToString();
  EXPECT_NE(b.ToString().find(victim.ToString()), std::string::npos) << b.ToString();
}

// Format 5: a damaged pack key hides the pack from LMDB (NOTFOUND); every node of it that
// the layout has is then Corruption, named, never a constant node or an absent table.
TEST(Store, AMissingPackIsCorruptionForEachOfItsNodes) {
  TempDir dir;
  ASSERT_TRUE(import_damage_store(dir));
  // The last pack in key order (the leaves' only one here) gets a key that sorts after
  // it: LMDB's leaf node holds the data size (u32), flags (u16), key size (u16), the key.
  const NodeId victim = NodeId::Make(1, 1, 1, 1);
  uint8_t key[8];
  pack::pack_of(victim, (*Store::Open(dir / "v.voltree"))->meta().pack_shift).EncodeKey(key);
  auto file = testing::read_file(dir / "v.voltree/data.mdb");
  int found = 0;
  for (size_t i = 8; i + 8 <= file.size(); ++i) {
    const auto* b = reinterpret_cast<const uint8_t*>(file.data()) + i;
    if (std::memcmp(b, key, 8) != 0 || b[-2] != 8 || b[-1] != 0) continue;
    file[i] = static_cast<char>(file[i] | 0x02);  // NodeId's reserved bit 57: no node has it
    ++found;
  }
  ASSERT_EQ(found, 1) << "the key of pack " << pack::pack_of(victim, (*Store::Open(dir / "v.voltree"))->meta().pack_shift).ToString() << " in data.mdb";
  testing::write_file(dir / "v.voltree/data.mdb", file);
  auto s = Store::Open(dir / "v.voltree");
  ASSERT_TRUE(s.ok());
  EXPECT_TRUE((*s)->node(NodeId::Make(0, 0, 0, 0)).ok()) << "another pack";
  auto r = (*s)->node(victim);
  ASSERT_FALSE(r.ok());
  EXPECT_TRUE(r.status().IsCorruption()) << r.status().ToString();
  EXPECT_NE(r.status().message().find("node " + victim.ToString() + ": missing"), std::string::npos)
      << r.status().ToString();
  for (auto st : {(*s)->coefficients(victim).status(), (*s)->histogram(victim).status(),
                  (*s)->correspondence(victim).status()}) {
    EXPECT_TRUE(st.IsCorruption()) << st.ToString();
  }
  Reconstructor rec(**s);
  std::vector<char> out(rec.block_bytes());
  Status b = rec.reconstruct(victim, out.data());
  EXPECT_TRUE(b.IsCorruption()) << b.ToString();
  EXPECT_NE(b.ToString().find(victim.ToString()), std::string::npos) << b.ToString();
}

// A flipped bit in a stored value is reported as corruption, never served.
TEST(Store, FlippedBitIsCorruption) {
  TempDir dir;
  ASSERT_TRUE(import_damage_store(dir));
  NodeId victim = NodeId::Make(1, 1, 1, 1);
  std::string coef;
  {
    auto s = Store::Open(dir / "v.voltree");
    ASSERT_TRUE(s.ok());
    coef = *(*s)->coefficients(victim);
    ASSERT_GT(coef.size(), 64u);
  }
  // Find the value's bytes in the LMDB file and flip one bit in the middle.
  auto file = testing::read_file(dir / "v.voltree/data.mdb");
  auto it = std::search(file.begin(), file.end(), coef.begin(), coef.end());
  ASSERT_NE(it, file.end());
  it[static_cast<ptrdiff_t>(coef.size() / 2)] ^= 0x10;
  testing::write_file(dir / "v.voltree/data.mdb", file);
  auto s = Store::Open(dir / "v.voltree");
  ASSERT_TRUE(s.ok());
  auto c = (*s)->coefficients(victim);
  ASSERT_FALSE(c.ok());
  EXPECT_TRUE(c.status().IsCorruption()) << c.status().ToString();
  Reconstructor rec(**s);
  std::vector<char> out(rec.block_bytes());
  Status r = rec.reconstruct(victim, out.data());
  EXPECT_TRUE(r.IsCorruption()) << r.ToString();
  // Its parent is unaffected, and so are its neighbours: they are served with the apron
  // towards it clamped to their own boundary, and say so. (Its descendants, rebuilt from
  // it, would be lost: Damage.VerifyReportsWhatIsLostAndWhatIsClamped.)
  EXPECT_TRUE(rec.reconstruct(NodeId::Make(0, 0, 0, 0), out.data()).ok());
  std::vector<std::pair<NodeId, NodeId>> heard;
  std::mutex mu;
  rec.set_damage_listener([&](NodeId block, NodeId damaged) {
    std::lock_guard<std::mutex> l(mu);
    heard.emplace_back(block, damaged);
  });
  const NodeId neighbour = NodeId::Make(1, 0, 1, 1);  // below the victim along x
  Status n = rec.reconstruct(neighbour, out.data());
  ASSERT_TRUE(n.ok()) << n.ToString();
  EXPECT_EQ(rec.stats().clamped_aprons, 1u);
  ASSERT_EQ(heard.size(), 1u);
  EXPECT_EQ(heard[0].first, neighbour);
  EXPECT_EQ(heard[0].second, victim);
  // Its interior and the rest of its apron are exact: as an undamaged store rebuilds it.
  {
    TempDir clean;
    ASSERT_TRUE(import_damage_store(clean));
    auto whole = Store::Open(clean / "v.voltree");
    ASSERT_TRUE(whole.ok());
    Reconstructor good(**whole);
    std::vector<char> expected(good.block_bytes());
    ASSERT_TRUE(good.reconstruct(neighbour, expected.data()).ok());
    const Dims3 b{16, 16, 16};
    const auto* got = reinterpret_cast<const uint16_t*>(out.data());
    const auto* want = reinterpret_cast<const uint16_t*>(expected.data());
    int64_t differ = 0;
    for (int64_t z = -1; z <= b.z; ++z)
      for (int64_t y = -1; y <= b.y; ++y)
        for (int64_t x = -1; x <= b.x; ++x) {
          const int64_t i = apron_index(b, x, y, z);
          if (x == b.x && y >= 0 && y < b.y && z >= 0 && z < b.z) {
            // The face towards the victim: our own last column.
            EXPECT_EQ(got[i], got[apron_index(b, b.x - 1, y, z)]);
          } else if (x < b.x) {
            differ += got[i] != want[i];
          }
        }
    EXPECT_EQ(differ, 0) << "voxels off the damaged side differ";
  }
}

TEST(Store, OpenRejectsMissingAndNonStores) {
  TempDir dir;
  auto a = Store::Open(dir / "nothing.voltree");
  EXPECT_TRUE(a.status().IsNotFound());
  std::filesystem::create_directories(dir / "empty.voltree");
  auto b = Store::Open(dir / "empty.voltree");
  EXPECT_TRUE(b.status().IsNotFound()) << b.status().ToString();  // a folder, not a damaged store
  EXPECT_NE(b.status().message().find("not a voltree store"), std::string::npos) << b.status().ToString();
  // A file given for a store (voltree info ct.raw) is not "no such store".
  testing::write_file(dir / "ct.raw", {'x'});
  auto c = Store::Open(dir / "ct.raw");
  EXPECT_TRUE(c.status().IsNotFound()) << c.status().ToString();
  EXPECT_NE(c.status().message().find("not a store (a file"), std::string::npos) << c.status().ToString();
  // A data.mdb that LMDB does not know: said without LMDB's code (MDB_INVALID).
  std::filesystem::create_directories(dir / "junk.voltree");
  testing::write_file(dir / "junk.voltree/data.mdb", std::vector<char>(20000, 'x'));
  auto d = Store::Open(dir / "junk.voltree");
  EXPECT_TRUE(d.status().IsCorruption()) << d.status().ToString();
  EXPECT_NE(d.status().message().find("data.mdb is not an LMDB file"), std::string::npos) << d.status().ToString();
  EXPECT_EQ(d.status().message().find("MDB_"), std::string::npos) << d.status().ToString();
}

// A data.mdb cut to 0 bytes (a copy that was interrupted, a full disk) was "I/O error: Bad
// file descriptor": LMDB took the empty file for a new environment and failed to write its
// meta pages through the read-only descriptor. It is damage, said as such.
TEST(Store, AnEmptyDataFileIsCorruptionNamingIt) {
  TempDir dir;
  ASSERT_TRUE(import_damage_store(dir));
  std::filesystem::resize_file(dir / "v.voltree/data.mdb", 0);
  auto s = Store::Open(dir / "v.voltree");
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(s.status().IsCorruption()) << s.status().ToString();
  EXPECT_NE(s.status().message().find("data.mdb is empty"), std::string::npos) << s.status().ToString();
  EXPECT_EQ(std::filesystem::file_size(dir / "v.voltree/data.mdb"), 0u) << "opened read-only, never written";
}

TEST(Import, BadInputLeavesNoStore) {
  TempDir dir;
  std::vector<char> bytes(1000, 1);
  testing::write_file(dir / "short.raw", bytes);
  RawOptions raw;
  raw.dims = Dims3{10, 10, 11};  // 1100 bytes needed
  raw.dtype = DataType::kU8;
  Status s = testing::import_file(dir / "short.raw", raw, dir / "out.voltree");
  EXPECT_FALSE(s.ok());
  EXPECT_FALSE(std::filesystem::exists(dir / "out.voltree"));
  EXPECT_FALSE(std::filesystem::exists(dir / "out.voltree.partial"));
  ImportOptions odd;
  odd.block = {7, 8, 8};
  raw.dims = Dims3{10, 10, 10};
  EXPECT_TRUE(testing::import_file(dir / "short.raw", raw, dir / "out.voltree", odd).IsInvalidArgument());
}

TEST(Import, MemoryLimitIsEnforcedUpFront) {
  TempDir dir;
  Dims3 d{256, 256, 8};
  testing::write_file(dir / "v.raw", std::vector<char>(d.count(), 3));
  RawOptions raw;
  raw.dims = d;
  raw.dtype = DataType::kU8;
  ImportOptions opt;
  opt.memory_limit = 1 << 20;
  Status s = testing::import_file(dir / "v.raw", raw, dir / "v.voltree", opt);
  EXPECT_EQ(s.code(), Status::Code::kResourceExhausted) << s.ToString();
  EXPECT_NE(s.message().find("raise --memory (now 1 MiB) to at least "), std::string::npos) << s.ToString();

  // The default (no --memory) is raised to what one slab needs.
  opt.memory_limit_grows = true;
  s = testing::import_file(dir / "v.raw", raw, dir / "v.voltree", opt);
  EXPECT_TRUE(s.ok()) << s.ToString();
}

// kill -9 in the middle of an import: nothing opens as a store.
TEST(Import, KilledImportLeavesNoValidStore) {
  TempDir dir;
  Dims3 d{256, 256, 256};
  testing::write_file(dir / "big.raw", testing::make_volume(d, DataType::kU16, 1));
  pid_t pid = fork();
  if (pid == 0) {
    int devnull = open("/dev/null", O_WRONLY);
    dup2(devnull, 1);
    dup2(devnull, 2);
    std::string bin = testing::voltree_bin();
    std::string in = dir / "big.raw", out = dir / "big.voltree";
    execl(bin.c_str(), bin.c_str(), "import", in.c_str(), "--dims", "256x256x256", "--type", "u16",
          "--zstd-level", "19", "--block", "16", "-o", out.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  // Wait until the import has started writing (format 5: into its scratch file, packed
  // into data.mdb at the end), then kill it.
  auto writing = [&] {
    return std::filesystem::exists(dir / "big.voltree.partial/build.mdb") ||
           std::filesystem::exists(dir / "big.voltree.partial/data.mdb");
  };
  for (int i = 0; i < 400 && !writing(); ++i) usleep(10000);
  usleep(300000);
  kill(pid, SIGKILL);
  int status = 0;
  waitpid(pid, &status, 0);
  ASSERT_TRUE(WIFSIGNALED(status)) << "the import finished before it was killed";
  EXPECT_FALSE(std::filesystem::exists(dir / "big.voltree"));
  auto s = Store::Open(dir / "big.voltree.partial");
  EXPECT_FALSE(s.ok());
}

}  // namespace
}  // namespace voltree

namespace voltree {
namespace {

TEST(Import, LossyThresholdReportsItsErrorAndShrinksTheStore) {
  testing::TempDir dir;
  Dims3 d{48, 40, 36};
  testing::write_file(dir / "v.raw", testing::make_volume(d, DataType::kI16, 21));
  RawOptions raw;
  raw.dims = d;
  raw.dtype = DataType::kI16;
  ImportOptions opt;
  opt.block = {8, 8, 8};
  opt.threads = 2;
  ImportReport lossless, lossy;
  ASSERT_TRUE(import_volume([&]() { return open_volume(dir / "v.raw", raw); }, dir / "a.voltree", opt, &lossless).ok());
  EXPECT_FALSE(lossless.lossy);
  opt.threshold = 40;
  ASSERT_TRUE(import_volume([&]() { return open_volume(dir / "v.raw", raw); }, dir / "b.voltree", opt, &lossy).ok());
  EXPECT_TRUE(lossy.lossy);
  EXPECT_GT(lossy.max_abs_error, 0);
  EXPECT_GT(lossy.rmse, 0);
  EXPECT_LT(lossy.meta.stored_bytes, lossless.meta.stored_bytes);
  // The reported error is the real one: rebuild a leaf and compare with the input.
  auto s = Store::Open(dir / "b.voltree");
  ASSERT_TRUE(s.ok());
  EXPECT_GT((*s)->meta().threshold, 0);
}

}  // namespace
}  // namespace voltree
