// voltree synth's generator and writer: determinism (independent of chunking and
// threads), dims, value ranges per type, odd dims, the multi-scale structure each kind
// promises, and the .nhdr sidecar opening through open_volume.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "storage/import.h"
#include "storage/store.h"
#include "storage/summary_tables.h"
#include "storage/synth.h"
#include "storage/volume_reader.h"

namespace voltree {
namespace {

namespace fs = std::filesystem;

std::vector<char> generate(const SynthOptions& o, int64_t chunk) {
  auto v = SynthVolume::Create(o);
  EXPECT_TRUE(v.ok()) << v.status().ToString();
  const int64_t plane = o.dims.x * o.dims.y * static_cast<int64_t>(dtype_size(o.dtype));
  std::vector<char> out(static_cast<size_t>(plane * o.dims.z));
  for (int64_t z = 0; z < o.dims.z; z += chunk) {
    (*v)->generate(z, std::min(chunk, o.dims.z - z), out.data() + z * plane);
  }
  return out;
}

SynthOptions opts(SynthKind k, Dims3 d, DataType t = DataType::kU8, uint64_t seed = 1) {
  SynthOptions o;
  o.kind = k;
  o.dims = d;
  o.dtype = t;
  o.seed = seed;
  return o;
}

std::vector<char> read_file(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  return std::vector<char>(std::istreambuf_iterator<char>(f), {});
}

class SynthTest : public ::testing::Test {
 public:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("voltree_synth_test_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  fs::path dir_;
};

const SynthKind kKinds[] = {SynthKind::kRm, SynthKind::kNoise, SynthKind::kMarschnerLobb};

TEST(SynthKinds, NamesRoundTrip) {
  for (SynthKind k : kKinds) EXPECT_EQ(parse_synth_kind(synth_kind_name(k)), k);
  EXPECT_EQ(parse_synth_kind("ml"), SynthKind::kMarschnerLobb);
  EXPECT_FALSE(parse_synth_kind("sphere"));
}

TEST(Synth, DeterministicAndIndependentOfChunking) {
  for (SynthKind k : kKinds) {
    auto o = opts(k, {40, 36, 24});
    auto a = generate(o, 1);
    auto b = generate(o, 7);
    auto c = generate(o, 24);
    EXPECT_EQ(a, b) << synth_kind_name(k);
    EXPECT_EQ(a, c) << synth_kind_name(k);
    if (k != SynthKind::kMarschnerLobb) {  // Marschner-Lobb has no randomness
      auto other = generate(opts(k, {40, 36, 24}, DataType::kU8, 2), 24);
      EXPECT_NE(a, other) << synth_kind_name(k) << ": the seed changes nothing";
    }
  }
}

TEST(Synth, InvalidDims) {
  EXPECT_FALSE(SynthVolume::Create(opts(SynthKind::kRm, {0, 4, 4})).ok());
  EXPECT_FALSE(SynthVolume::Create(opts(SynthKind::kNoise, {4, -1, 4})).ok());
  auto r = SynthVolume::Create(opts(SynthKind::kNoise, {int64_t{1} << 17, int64_t{1} << 17, 1}));
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("too large"), std::string::npos);
}

TEST(Synth, ValueRangesPerType) {
  for (SynthKind k : kKinds) {
    const Dims3 d{33, 17, 9};  // odd in every axis
    auto u8 = generate(opts(k, d, DataType::kU8), 4);
    ASSERT_EQ(u8.size(), static_cast<size_t>(d.count()));
    auto f32b = generate(opts(k, d, DataType::kF32), 3);
    ASSERT_EQ(f32b.size(), static_cast<size_t>(d.count()) * 4);
    auto u16b = generate(opts(k, d, DataType::kU16), 5);
    auto i16b = generate(opts(k, d, DataType::kI16), 9);
    std::vector<float> f(static_cast<size_t>(d.count()));
    std::memcpy(f.data(), f32b.data(), f32b.size());
    std::vector<uint16_t> u16(f.size());
    std::memcpy(u16.data(), u16b.data(), u16b.size());
    std::vector<int16_t> i16(f.size());
    std::memcpy(i16.data(), i16b.data(), i16b.size());
    for (size_t i = 0; i < f.size(); ++i) {
      ASSERT_GE(f[i], 0.0f);
      ASSERT_LE(f[i], 1.0f);
      // Every type is the same field, quantised.
      ASSERT_EQ(static_cast<uint8_t>(u8[i]), static_cast<int>(f[i] * 255.0f + 0.5f)) << i;
      ASSERT_EQ(u16[i], static_cast<int>(f[i] * 65535.0f + 0.5f)) << i;
      ASSERT_EQ(i16[i], static_cast<int>(f[i] * 65535.0f + 0.5f) - 32768) << i;
    }
  }
}

TEST(Synth, RmIsTwoExactPlateausWithAThinDetailedMixingLayer) {
  const Dims3 d{96, 80, 96};
  auto v = generate(opts(SynthKind::kRm, d), 16);
  const int64_t plane = d.x * d.y;
  std::map<uint8_t, int64_t> hist;
  for (char c : v) hist[static_cast<uint8_t>(c)]++;
  const uint8_t heavy = static_cast<uint8_t>(0.8f * 255 + 0.5f), light = static_cast<uint8_t>(0.2f * 255 + 0.5f);
  // Mostly the two plateaus...
  EXPECT_GT(hist[heavy] + hist[light], v.size() * 6 / 10);
  EXPECT_GT(hist[heavy], v.size() / 5);
  EXPECT_GT(hist[light], v.size() / 5);
  // ...exactly constant far from the layer (bottom heavy, top light)...
  for (int64_t i = 0; i < plane; ++i) {
    ASSERT_EQ(static_cast<uint8_t>(v[static_cast<size_t>(i)]), heavy);
    ASSERT_EQ(static_cast<uint8_t>(v[static_cast<size_t>((d.z - 1) * plane + i)]), light);
  }
  // ...with a mixing zone full of intermediate values.
  int intermediate = 0;
  for (const auto& [value, n] : hist) intermediate += value > light && value < heavy && n > 0;
  EXPECT_GT(intermediate, 100);
  // Fingers: the interface height varies across (x, y) by a good part of the depth.
  int64_t lo = d.z, hi = 0;
  for (int64_t y = 0; y < d.y; ++y) {
    for (int64_t x = 0; x < d.x; ++x) {
      int64_t z = 0;
      while (z < d.z && static_cast<uint8_t>(v[static_cast<size_t>(z * plane + y * d.x + x)]) == heavy) ++z;
      lo = std::min(lo, z);
      hi = std::max(hi, z);
    }
  }
  EXPECT_GT(hi - lo, d.z / 5);
}

// Mean |difference| between voxels `lag` apart along x.
double roughness(const std::vector<char>& v, const Dims3& d, int64_t lag) {
  double s = 0;
  int64_t n = 0;
  for (int64_t z = 0; z < d.z; ++z) {
    for (int64_t y = 0; y < d.y; ++y) {
      for (int64_t x = 0; x + lag < d.x; ++x) {
        const size_t i = static_cast<size_t>((z * d.y + y) * d.x + x);
        s += std::abs(static_cast<uint8_t>(v[i]) - static_cast<uint8_t>(v[i + static_cast<size_t>(lag)]));
        ++n;
      }
    }
  }
  return s / static_cast<double>(n);
}

TEST(Synth, NoiseHasStructureAtEveryScale) {
  const Dims3 d{128, 64, 32};
  auto v = generate(opts(SynthKind::kNoise, d), 8);
  auto [mn, mx] = std::minmax_element(v.begin(), v.end(), [](char a, char b) {
    return static_cast<uint8_t>(a) < static_cast<uint8_t>(b);
  });
  EXPECT_LT(static_cast<uint8_t>(*mn), 40);
  EXPECT_GT(static_cast<uint8_t>(*mx), 215);
  // fBm: differences grow with the lag at every scale, and neighbours differ (fine detail).
  double prev = 0;
  for (int64_t lag : {1, 2, 4, 8, 16, 32}) {
    double r = roughness(v, d, lag);
    EXPECT_GT(r, prev * 1.1) << "lag " << lag;
    prev = r;
  }
  EXPECT_GT(roughness(v, d, 1), 1.0);
}

TEST(Synth, MarschnerLobbMatchesTheFormula) {
  const Dims3 d{41, 41, 41};
  auto o = opts(SynthKind::kMarschnerLobb, d, DataType::kF32);
  auto b = generate(o, 41);
  std::vector<float> f(static_cast<size_t>(d.count()));
  std::memcpy(f.data(), b.data(), b.size());
  const double kPi = 3.14159265358979323846;
  for (int64_t z = 0; z < d.z; z += 5) {
    for (int64_t y = 0; y < d.y; y += 3) {
      for (int64_t x = 0; x < d.x; x += 7) {
        auto c = [](int64_t i, int64_t n) { return -1 + 2 * (i + 0.5) / static_cast<double>(n); };
        const double xx = c(x, d.x), yy = c(y, d.y), zz = c(z, d.z);
        const double r = std::sqrt(xx * xx + yy * yy);
        const double want = (1 - std::sin(kPi * zz / 2) + 0.25 * (1 + std::cos(2 * kPi * 6 * std::cos(kPi * r / 2)))) /
                            (2 * 1.25);
        EXPECT_NEAR(f[static_cast<size_t>((z * d.y + y) * d.x + x)], want, 1e-5);
      }
    }
  }
}

TEST_F(SynthTest, WriterMatchesGeneratorAndTheNhdrOpens) {
  for (DataType t : {DataType::kU8, DataType::kU16, DataType::kF32}) {
    const Dims3 d{37, 23, 19};
    auto o = opts(SynthKind::kRm, d, t, 7);
    const std::string raw = (dir_ / (std::string("v_") + dtype_name(t) + ".raw")).string();
    SynthWriteOptions w;
    w.threads = 2;
    w.batch_bytes = 1;  // one plane per thread per batch: many batches, both buffers used
    int64_t last_done = 0, calls = 0;
    w.progress = [&](int64_t done, int64_t total) {
      EXPECT_GT(done, last_done);
      EXPECT_EQ(total, d.z);
      last_done = done;
      ++calls;
    };
    auto r = write_synth_volume(o, raw, w);
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    EXPECT_EQ(last_done, d.z);
    EXPECT_EQ(calls, (d.z + 1) / 2);
    EXPECT_EQ(r->nhdr_path, (dir_ / (std::string("v_") + dtype_name(t) + ".nhdr")).string());
    EXPECT_FALSE(fs::exists(raw + ".partial"));
    auto bytes = read_file(raw);
    EXPECT_EQ(static_cast<int64_t>(bytes.size()), d.count() * static_cast<int64_t>(dtype_size(t)));
    EXPECT_EQ(r->bytes, static_cast<int64_t>(bytes.size()));
    EXPECT_EQ(bytes, generate(o, 19));  // threads and batches change nothing

    auto vol = open_volume(r->nhdr_path, RawOptions{});
    ASSERT_TRUE(vol.ok()) << vol.status().ToString();
    EXPECT_EQ((*vol)->info().dims, d);
    EXPECT_EQ((*vol)->info().dtype, t);
    EXPECT_EQ((*vol)->info().format, "nrrd");
    std::vector<char> via(bytes.size());
    ASSERT_TRUE((*vol)->read_planes(0, d.z, via.data()).ok());
    EXPECT_EQ(via, bytes);
  }
}

TEST_F(SynthTest, WriterErrors) {
  auto o = opts(SynthKind::kNoise, {8, 8, 8});
  auto missing_dir = write_synth_volume(o, (dir_ / "no" / "such" / "dir.raw").string());
  ASSERT_FALSE(missing_dir.ok());
  EXPECT_NE(missing_dir.status().message().find("dir.raw"), std::string::npos) << missing_dir.status().ToString();
  auto self = write_synth_volume(o, (dir_ / "x.nhdr").string());
  ASSERT_FALSE(self.ok());
  auto bad = write_synth_volume(opts(SynthKind::kRm, {8, 0, 8}), (dir_ / "b.raw").string());
  EXPECT_TRUE(bad.status().IsInvalidArgument()) << bad.status().ToString();
  // Far more than any disk: refused up front, nothing left behind.
  auto huge = write_synth_volume(opts(SynthKind::kRm, {1 << 20, 1 << 12, 1 << 20}), (dir_ / "h.raw").string());
  ASSERT_FALSE(huge.ok());
  EXPECT_EQ(huge.status().code(), Status::Code::kResourceExhausted) << huge.status().ToString();
  EXPECT_TRUE(fs::is_empty(dir_));
}

// --- voltree import synth:KIND:WxHxD (the generator as an import source) ----------------

TEST(SynthSpec, ParsesKindAndDimsAndNamesTheSyntaxOnErrors) {
  SynthOptions o;
  o.dtype = DataType::kU16;
  ASSERT_TRUE(parse_synth_spec("synth:noise:8x9x10", &o).ok());
  EXPECT_EQ(o.kind, SynthKind::kNoise);
  EXPECT_EQ(o.dims.x, 8);
  EXPECT_EQ(o.dims.y, 9);
  EXPECT_EQ(o.dims.z, 10);
  EXPECT_EQ(o.dtype, DataType::kU16);  // left to the flags
  ASSERT_TRUE(parse_synth_spec("synth:ml:4x4x4", &o).ok());
  EXPECT_EQ(o.kind, SynthKind::kMarschnerLobb);
  for (const char* bad : {"synth:", "synth:rm", "synth:rm:", "synth:sphere:8x8x8", "synth:rm:8x8", "synth:rm:0x8x8",
                          "rm:8x8x8", "synth:rm:8x8x8x"}) {
    Status s = parse_synth_spec(bad, &o);
    EXPECT_EQ(s.code(), Status::Code::kInvalidArgument) << bad;
    EXPECT_NE(s.message().find("synth:KIND:WxHxD"), std::string::npos) << bad << ": " << s.message();
  }
}

// The reader hands out what the generator writes, for any read pattern (one plane at a
// time as the import's first pass, a window of planes as its second, gaps skipped).
TEST_F(SynthTest, ReaderPlanesEqualTheGeneratorForAnyReadPattern) {
  for (SynthKind k : kKinds) {
    SynthOptions o = opts(k, {13, 7, 23});
    o.dtype = DataType::kI16;
    auto vol = SynthVolume::Create(o);
    ASSERT_TRUE(vol.ok());
    const size_t plane = 13 * 7 * 2;
    std::vector<char> want(plane * 23);
    (*vol)->generate(0, 23, want.data());
    for (int threads : {1, 2, 3}) {
      auto r = open_synth_reader(o, threads);
      ASSERT_TRUE(r.ok());
      EXPECT_EQ((*r)->info().format, "synth");
      EXPECT_EQ((*r)->info().dims.z, 23);
      std::vector<char> got(plane * 23);
      const int64_t steps[][2] = {{0, 1}, {1, 1}, {2, 5}, {9, 2}, {14, 9}};  // planes 7, 8 skipped
      for (const auto& s : steps) ASSERT_TRUE((*r)->read_planes(s[0], s[1], got.data() + s[0] * plane).ok());
      for (const auto& s : steps)
        EXPECT_EQ(std::memcmp(got.data() + s[0] * plane, want.data() + s[0] * plane, s[1] * plane), 0)
            << synth_kind_name(k) << " threads " << threads << " planes " << s[0] << "+" << s[1];
      EXPECT_FALSE((*r)->read_planes(20, 4, got.data()).ok());  // past the end
    }
  }
}

// Importing synth:KIND:WxHxD gives the store that writing the file with voltree synth and
// importing it gives: the same node records, coefficients, histograms and tables.
TEST_F(SynthTest, ImportOfTheGeneratorEqualsImportOfTheWrittenFile) {
  for (SynthKind k : kKinds) {
    SynthOptions o = opts(k, {40, 36, 30});  // several blocks and levels, odd edges
    const std::string raw = (dir_ / (std::string(synth_kind_name(k)) + ".raw")).string();
    auto written = write_synth_volume(o, raw);
    ASSERT_TRUE(written.ok()) << written.status().ToString();
    ImportOptions io;
    io.block = {8, 8, 8};
    ImportReport from_file_report, from_synth_report;
    const std::string from_file = (dir_ / "file.voltree").string(), from_synth = (dir_ / "synth.voltree").string();
    io.overwrite = true;
    ASSERT_TRUE(import_volume([&]() { return open_volume(written->nhdr_path, {}); }, from_file, io, &from_file_report).ok());
    ASSERT_TRUE(import_volume([&]() { return open_synth_reader(o, 2); }, from_synth, io, &from_synth_report).ok());
    auto a = Store::Open(from_file);
    auto b = Store::Open(from_synth);
    ASSERT_TRUE(a.ok() && b.ok());
    EXPECT_EQ((*a)->meta().value_min, (*b)->meta().value_min);
    EXPECT_EQ((*a)->meta().value_max, (*b)->meta().value_max);
    int64_t nodes = 0;
    Status s = (*a)->for_each_node([&](NodeId id, const NodeRecord& ra) -> Status {
      ++nodes;
      auto rb = (*b)->node(id);
      EXPECT_TRUE(rb.ok()) << id.ToString();
      if (!rb.ok()) return Status::Ok();
      EXPECT_EQ(ra.Encode(), rb->Encode()) << synth_kind_name(k) << " " << id.ToString();
      EXPECT_EQ(*(*a)->coefficients(id), *(*b)->coefficients(id)) << id.ToString();
      EXPECT_EQ((*a)->histogram(id)->count, (*b)->histogram(id)->count) << id.ToString();
      if (id.level() > 0) {
        auto ca = (*a)->correspondence(id), cb = (*b)->correspondence(id);
        EXPECT_EQ(ca->entries.size(), cb->entries.size()) << id.ToString();
        for (size_t e = 0; e < std::min(ca->entries.size(), cb->entries.size()); ++e) {
          EXPECT_EQ(ca->entries[e].parent, cb->entries[e].parent);
          EXPECT_EQ(ca->entries[e].child, cb->entries[e].child);
          EXPECT_EQ(ca->entries[e].count, cb->entries[e].count);
        }
      }
      return Status::Ok();
    });
    ASSERT_TRUE(s.ok());
    EXPECT_EQ(nodes, (*b)->layout().node_count());
    EXPECT_GT(nodes, 9);
  }
}

}  // namespace
}  // namespace voltree
