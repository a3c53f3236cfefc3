// The volume readers against files written here (raw, NRRD raw/gzip) and the real
// samples (cranium.raw, ch2.nii.gz), and every bad-input case: each must be a non-ok
// Status whose message names the problem.
#include <gtest/gtest.h>
#include <unistd.h>
#include <zlib.h>

#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "storage/volume_reader.h"

namespace voltree {
namespace {

namespace fs = std::filesystem;

const std::string kSamples = std::string(VOLTREE_SOURCE_DIR) + "/data/samples";

class ReaderTest : public ::testing::Test {
 public:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("voltree_reader_test_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string path(const std::string& name) const { return (dir_ / name).string(); }

  std::string write(const std::string& name, const std::string& bytes) const {
    std::ofstream f(path(name), std::ios::binary);
    f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    return path(name);
  }

  fs::path dir_;
};

std::string bytes_of(const void* p, size_t n) { return std::string(static_cast<const char*>(p), n); }

// Deterministic test pattern of n values of T covering the type's range.
template <typename T>
std::vector<T> pattern(size_t n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::vector<T> v(n);
  for (auto& x : v) {
    if constexpr (std::is_floating_point_v<T>) {
      x = std::uniform_real_distribution<T>(-1000, 1000)(rng);
    } else {
      x = static_cast<T>(rng());
    }
  }
  return v;
}

template <typename T>
std::string big_endian_bytes(const std::vector<T>& v) {
  std::string s = bytes_of(v.data(), v.size() * sizeof(T));
  for (size_t i = 0; i < v.size(); ++i) std::reverse(s.begin() + i * sizeof(T), s.begin() + (i + 1) * sizeof(T));
  return s;
}

// Reads the whole volume plane by plane in chunks of `chunk` planes.
template <typename T>
std::vector<T> read_all(VolumeReader& r, int64_t chunk, Status* status) {
  const auto& d = r.info().dims;
  std::vector<T> out(static_cast<size_t>(d.count()));
  for (int64_t z = 0; z < d.z; z += chunk) {
    int64_t nz = std::min(chunk, d.z - z);
    Status s = r.read_planes(z, nz, out.data() + z * d.x * d.y);
    if (!s.ok()) {
      *status = s;
      return {};
    }
  }
  *status = Status::Ok();
  return out;
}

RawOptions raw_opts(Dims3 d, DataType t) {
  RawOptions o;
  o.dims = d;
  o.dtype = t;
  return o;
}

// ---- raw ----

template <typename T>
void check_raw_round_trip(ReaderTest* t, const std::string& file, DataType dtype, bool big) {
  const Dims3 d{7, 5, 3};
  auto v = pattern<T>(static_cast<size_t>(d.count()), 17);
  std::string bytes = big ? big_endian_bytes(v) : bytes_of(v.data(), v.size() * sizeof(T));
  std::string p = t->write(file, bytes);
  RawOptions o = raw_opts(d, dtype);
  o.big_endian = big;
  o.spacing = Vec3{0.5, 0.25, 2};
  auto r = open_volume(p, o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ((*r)->info().dims, d);
  EXPECT_EQ((*r)->info().dtype, dtype);
  EXPECT_EQ((*r)->info().format, "raw");
  EXPECT_DOUBLE_EQ((*r)->info().spacing.y, 0.25);
  Status s;
  auto got = read_all<T>(**r, 2, &s);
  ASSERT_TRUE(s.ok()) << s.ToString();
  EXPECT_EQ(0, std::memcmp(got.data(), v.data(), v.size() * sizeof(T)));
}

TEST_F(ReaderTest, RawEveryTypeBothEndians) {
  for (bool big : {false, true}) {
    check_raw_round_trip<uint8_t>(this, "a.raw", DataType::kU8, big);
    check_raw_round_trip<uint16_t>(this, "b.raw", DataType::kU16, big);
    check_raw_round_trip<int16_t>(this, "c.bin", DataType::kI16, big);
    check_raw_round_trip<float>(this, "d.dat", DataType::kF32, big);
  }
}

TEST_F(ReaderTest, RawHeaderBytesAndPlaneGapsAreSkipped) {
  const Dims3 d{4, 3, 6};
  auto v = pattern<uint16_t>(static_cast<size_t>(d.count()), 3);
  std::string p = write("h.raw", std::string(100, 'H') + bytes_of(v.data(), v.size() * 2));
  RawOptions o = raw_opts(d, DataType::kU16);
  o.header_bytes = 100;
  auto r = open_volume(p, o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  std::vector<uint16_t> plane(12 * 2);
  ASSERT_TRUE((*r)->read_planes(1, 1, plane.data()).ok());
  EXPECT_EQ(0, std::memcmp(plane.data(), v.data() + 12, 24));
  ASSERT_TRUE((*r)->read_planes(4, 2, plane.data()).ok());  // skips plane 2, 3
  EXPECT_EQ(0, std::memcmp(plane.data(), v.data() + 48, 48));
  // Going backwards breaks the streaming contract.
  Status back = (*r)->read_planes(0, 1, plane.data());
  EXPECT_TRUE(back.IsInvalidArgument()) << back.ToString();
}

TEST_F(ReaderTest, CraniumSampleOpensAndSizeMismatchIsExplained) {
  std::string p = kSamples + "/cranium.raw";
  ASSERT_TRUE(fs::exists(p)) << "run scripts/fetch-samples.sh";
  auto ok = open_volume(p, raw_opts({256, 256, 108}, DataType::kI16));
  ASSERT_TRUE(ok.ok()) << ok.status().ToString();
  std::vector<int16_t> planes(256 * 256 * 108);
  ASSERT_TRUE((*ok)->read_planes(0, 108, planes.data()).ok());
  std::ifstream f(p, std::ios::binary);
  std::vector<int16_t> direct(planes.size());
  f.read(reinterpret_cast<char*>(direct.data()), static_cast<std::streamsize>(direct.size() * 2));
  EXPECT_EQ(planes, direct);

  auto bad = open_volume(p, raw_opts({256, 256, 100}, DataType::kI16));
  ASSERT_FALSE(bad.ok());
  EXPECT_TRUE(bad.status().IsInvalidArgument());
  EXPECT_NE(bad.status().message().find("file is 14155776 bytes, but 256x256x100 i16 needs 13107200"),
            std::string::npos)
      << bad.status().message();
  EXPECT_NE(bad.status().message().find("holds 108 planes"), std::string::npos)
      << bad.status().message();
  auto wrong_type = open_volume(p, raw_opts({256, 256, 108}, DataType::kF32));
  ASSERT_FALSE(wrong_type.ok());
  EXPECT_NE(wrong_type.status().message().find("f32 needs 28311552"), std::string::npos)
      << wrong_type.status().message();
}

TEST_F(ReaderTest, RawBadInputs) {
  std::string p = write("x.raw", std::string(60, '\0'));
  auto no_dims = open_volume(p, RawOptions{});
  ASSERT_FALSE(no_dims.ok());
  EXPECT_NE(no_dims.status().message().find("--dims"), std::string::npos);
  RawOptions no_type;
  no_type.dims = Dims3{3, 4, 5};
  auto nt = open_volume(p, no_type);
  ASSERT_FALSE(nt.ok());
  EXPECT_NE(nt.status().message().find("--type"), std::string::npos);
  auto zero = open_volume(p, raw_opts({3, 0, 5}, DataType::kU8));
  ASSERT_FALSE(zero.ok());
  EXPECT_NE(zero.status().message().find("must all be >= 1"), std::string::npos);
  auto huge = open_volume(p, raw_opts({int64_t{1} << 30, int64_t{1} << 30, int64_t{1} << 30}, DataType::kU8));
  ASSERT_FALSE(huge.ok());
  EXPECT_NE(huge.status().message().find("too large"), std::string::npos);
  auto missing = open_volume(path("nope.raw"), raw_opts({3, 4, 5}, DataType::kU8));
  ASSERT_FALSE(missing.ok());
  EXPECT_TRUE(missing.status().IsNotFound()) << missing.status().ToString();
  auto ext = open_volume(write("x.vol", "abc"), raw_opts({3, 1, 1}, DataType::kU8));
  ASSERT_FALSE(ext.ok());
  EXPECT_TRUE(ext.status().IsInvalidArgument());
  EXPECT_NE(ext.status().message().find("unknown volume format"), std::string::npos);
  RawOptions neg = raw_opts({3, 4, 5}, DataType::kU8);
  neg.spacing = Vec3{1, -1, 1};
  auto ns = open_volume(p, neg);
  ASSERT_FALSE(ns.ok());
  EXPECT_NE(ns.status().message().find("spacing"), std::string::npos);
  auto dir = open_volume(dir_.string() + "/", raw_opts({3, 4, 5}, DataType::kU8));
  EXPECT_FALSE(dir.ok());
}

TEST_F(ReaderTest, RawFileShrinkingAfterOpenIsReportedAtTheRead) {
  const Dims3 d{8, 8, 8};
  std::string p = write("s.raw", std::string(512, 'a'));
  auto r = open_volume(p, raw_opts(d, DataType::kU8));
  ASSERT_TRUE(r.ok());
  fs::resize_file(p, 200);  // another process truncates the file under us
  std::vector<uint8_t> buf(512);
  ASSERT_TRUE((*r)->read_planes(0, 3, buf.data()).ok());  // bytes 0..191
  Status s = (*r)->read_planes(3, 2, buf.data());
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(s.IsCorruption()) << s.ToString();
  EXPECT_NE(s.message().find("planes 3..4"), std::string::npos) << s.message();
  // Sticky: the stream is unusable afterwards.
  EXPECT_FALSE((*r)->read_planes(5, 1, buf.data()).ok());
}

}  // namespace
}  // namespace voltree
