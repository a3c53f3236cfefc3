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
#include "tests/nifti_test_file.h"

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
    check_raw_round_trip<int8_t>(this, "e.raw", DataType::kI8, big);
    check_raw_round_trip<uint32_t>(this, "f.raw", DataType::kU32, big);
    check_raw_round_trip<int32_t>(this, "g.raw", DataType::kI32, big);
    check_raw_round_trip<double>(this, "h.raw", DataType::kF64, big);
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

// ---- NRRD ----

std::string gzip_bytes(const std::string& in) {
  uLongf cap = compressBound(static_cast<uLong>(in.size())) + 64;
  std::string out(cap, '\0');
  z_stream zs{};
  deflateInit2(&zs, 6, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY);  // 15+16: gzip wrapper
  zs.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(in.data()));
  zs.avail_in = static_cast<uInt>(in.size());
  zs.next_out = reinterpret_cast<Bytef*>(out.data());
  zs.avail_out = static_cast<uInt>(out.size());
  EXPECT_EQ(deflate(&zs, Z_FINISH), Z_STREAM_END);
  out.resize(zs.total_out);
  deflateEnd(&zs);
  return out;
}

std::string nrrd_header(const std::string& type, Dims3 d, const std::string& encoding,
                        const std::string& endian, const std::string& extra = "") {
  std::string h = "NRRD0004\n# written by reader_test\ntype: " + type + "\ndimension: 3\nsizes: " +
                  std::to_string(d.x) + " " + std::to_string(d.y) + " " + std::to_string(d.z) +
                  "\nencoding: " + encoding + "\n";
  if (!endian.empty()) h += "endian: " + endian + "\n";
  return h + "content:=key value pairs are ignored\n" + extra;
}

TEST_F(ReaderTest, NrrdAttachedRawAndGzipRoundTrip) {
  const Dims3 d{9, 4, 5};
  auto u16 = pattern<uint16_t>(static_cast<size_t>(d.count()), 5);
  std::string p = write("a.nrrd", nrrd_header("unsigned short", d, "raw", "little",
                                              "spacings: 0.5 0.75 2\n") +
                                      "\n" + bytes_of(u16.data(), u16.size() * 2));
  auto r = open_volume(p, RawOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ((*r)->info().dims, d);
  EXPECT_EQ((*r)->info().dtype, DataType::kU16);
  EXPECT_EQ((*r)->info().format, "nrrd");
  EXPECT_DOUBLE_EQ((*r)->info().spacing.y, 0.75);
  Status s;
  EXPECT_EQ(read_all<uint16_t>(**r, 3, &s), u16);
  ASSERT_TRUE(s.ok()) << s.ToString();

  auto f32 = pattern<float>(static_cast<size_t>(d.count()), 6);
  std::string pg = write("g.nrrd", nrrd_header("float", d, "gzip", "big",
                                               "space directions: (0,1.5,0) (3,0,4) (0,0,-2)\n") +
                                       "\n" + gzip_bytes(big_endian_bytes(f32)));
  auto g = open_volume(pg, RawOptions{});
  ASSERT_TRUE(g.ok()) << g.status().ToString();
  EXPECT_EQ((*g)->info().dtype, DataType::kF32);
  EXPECT_DOUBLE_EQ((*g)->info().spacing.x, 1.5);
  EXPECT_DOUBLE_EQ((*g)->info().spacing.y, 5.0);
  EXPECT_DOUBLE_EQ((*g)->info().spacing.z, 2.0);
  auto got = read_all<float>(**g, 2, &s);
  ASSERT_TRUE(s.ok()) << s.ToString();
  EXPECT_EQ(0, std::memcmp(got.data(), f32.data(), f32.size() * 4));
}

TEST_F(ReaderTest, NrrdTypeSpellings) {
  const Dims3 d{2, 2, 2};
  const std::pair<const char*, DataType> kSpellings[] = {
      {"uchar", DataType::kU8},   {"unsigned char", DataType::kU8}, {"uint8", DataType::kU8},
      {"uint8_t", DataType::kU8}, {"ushort", DataType::kU16},       {"uint16_t", DataType::kU16},
      {"unsigned short int", DataType::kU16}, {"short", DataType::kI16}, {"short int", DataType::kI16},
      {"signed short", DataType::kI16}, {"signed short int", DataType::kI16}, {"int16", DataType::kI16},
      {"int16_t", DataType::kI16}, {"float", DataType::kF32},
      {"signed char", DataType::kI8}, {"int8", DataType::kI8}, {"int8_t", DataType::kI8},
      {"uint", DataType::kU32}, {"unsigned int", DataType::kU32}, {"uint32", DataType::kU32},
      {"uint32_t", DataType::kU32}, {"int", DataType::kI32}, {"signed int", DataType::kI32},
      {"int32", DataType::kI32}, {"int32_t", DataType::kI32}, {"double", DataType::kF64}};
  for (const auto& [name, t] : kSpellings) {
    std::string p = write("t.nrrd", nrrd_header(name, d, "raw", "little") + "\n" +
                                        std::string(8 * dtype_size(t), '\1'));
    auto r = open_volume(p, RawOptions{});
    ASSERT_TRUE(r.ok()) << name << ": " << r.status().ToString();
    EXPECT_EQ((*r)->info().dtype, t) << name;
  }
}

TEST_F(ReaderTest, NhdrDetachedWithSkipsAndOverrides) {
  const Dims3 d{5, 3, 4};
  auto i16 = pattern<int16_t>(static_cast<size_t>(d.count()), 9);
  fs::create_directories(dir_ / "sub");
  write("sub/data.bin", "line one\nline two\n" + std::string(7, 'x') + bytes_of(i16.data(), i16.size() * 2));
  std::string p = write("d.nhdr", nrrd_header("short", d, "raw", "little",
                                              "data file: sub/data.bin\nline skip: 2\nbyte skip: 7\n"));
  RawOptions o;
  o.spacing = Vec3{2, 2, 3};
  o.dims = d;  // agrees with the header
  auto r = open_volume(p, o);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_DOUBLE_EQ((*r)->info().spacing.z, 3.0);
  Status s;
  EXPECT_EQ(read_all<int16_t>(**r, 4, &s), i16);
  ASSERT_TRUE(s.ok()) << s.ToString();

  // byte skip -1: the data are the last bytes of the file.
  write("tail.bin", std::string(33, 'j') + bytes_of(i16.data(), i16.size() * 2));
  std::string pt = write("t.nhdr", nrrd_header("int16", d, "raw", "little",
                                               "datafile: tail.bin\nbyte skip: -1\n"));
  auto t = open_volume(pt, RawOptions{});
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_EQ(read_all<int16_t>(**t, 1, &s), i16);

  // Detached gzip, with byte skip applied after decoding.
  write("z.raw.gz", gzip_bytes(std::string(11, 's') + big_endian_bytes(i16)));
  std::string pz = write("z.nhdr", nrrd_header("short", d, "gz", "big", "data file: z.raw.gz\nbyte skip: 11\n"));
  auto z = open_volume(pz, RawOptions{});
  ASSERT_TRUE(z.ok()) << z.status().ToString();
  EXPECT_EQ(read_all<int16_t>(**z, 3, &s), i16);
  ASSERT_TRUE(s.ok()) << s.ToString();

  RawOptions wrong;
  wrong.dims = Dims3{5, 3, 5};
  auto w = open_volume(p, wrong);
  ASSERT_FALSE(w.ok());
  EXPECT_NE(w.status().message().find("disagree"), std::string::npos) << w.status().message();
}

// Opens `p` and expects a non-ok status whose message contains `needle`.
void expect_open_error(const std::string& p, const std::string& needle) {
  auto r = open_volume(p, RawOptions{});
  ASSERT_FALSE(r.ok()) << p << " opened, expected an error containing '" << needle << "'";
  EXPECT_NE(r.status().message().find(needle), std::string::npos)
      << "message: " << r.status().ToString() << "\nexpected: " << needle;
}

TEST_F(ReaderTest, NrrdBadInputs) {
  const Dims3 d{4, 4, 4};
  const std::string data(128, '\2');
  expect_open_error(write("t1.nrrd", nrrd_header("int64", d, "raw", "little") + "\n" + data),
                    "type 'int64' is not supported");
  expect_open_error(write("t2.nrrd", nrrd_header("short", d, "ascii", "little") + "\n" + data),
                    "encoding 'ascii' is not supported");
  expect_open_error(write("t3.nrrd", nrrd_header("short", d, "raw", "") + "\n" + data),
                    "no 'endian' field");
  expect_open_error(write("t4.nrrd", nrrd_header("short", d, "raw", "little") + "\n" + data.substr(0, 100)),
                    "holds 100 data bytes after the header, but 4x4x4 i16 needs 128");
  expect_open_error(write("t5.nrrd", nrrd_header("short", d, "raw", "little") + "\n" + data + "xx"),
                    "holds 130 data bytes");
  expect_open_error(write("t6.nrrd", "NRRD0004\ntype: short\ndimension: 3\nsizes: 4 x 4\nencoding: raw\n\n"),
                    "'x' is not a number");
  expect_open_error(write("t7.nrrd", "NRRD0004\ntype: short\ndimension: 3\nsizes: 4 4\nencoding: raw\n\n"),
                    "has 2 values, expected 3");
  expect_open_error(write("t8.nrrd", "NRRD0004\ntype: short\ndimension: 3\nsizes: 4 0 4\nencoding: raw\nendian: little\n\n"),
                    "must all be >= 1");
  expect_open_error(write("t9.nrrd", "NRRD0004\ntype: short\ndimension: 2\nsizes: 4 4\nencoding: raw\n\n"),
                    "only 3-D volumes");
  expect_open_error(write("t10.nrrd", "NRRD0004\ndimension: 3\nsizes: 4 4 4\nencoding: raw\n\n"),
                    "no 'type' field");
  expect_open_error(write("t11.nrrd", std::string("\x89PNG\r\n\x1a\n garbage garbage", 24)),
                    "not a NRRD file");
  expect_open_error(write("t12.nrrd", ""), "empty file");
  expect_open_error(write("t13.nrrd", "NRRD0004\ntype short\n\n"), "is not 'field: value'");
  expect_open_error(write("t14.nhdr", nrrd_header("uchar", d, "raw", "", "data file: missing.raw\n")),
                    "missing.raw: no such file");
  expect_open_error(write("t15.nhdr", nrrd_header("uchar", d, "raw", "")), "names no data file");
  expect_open_error(write("t16.nrrd", nrrd_header("uchar", d, "gzip", "") + "\n" + data.substr(0, 64)),
                    "should be gzip-compressed but is not");
  expect_open_error(write("t17.nrrd", nrrd_header("uchar", d, "raw", "", "space directions: (1,0,0) none (0,0,1)\n") +
                                          "\n" + data.substr(0, 64)),
                    "space directions");
  expect_open_error(write("t18.nhdr", nrrd_header("uchar", d, "raw", "", "data file: slice%03d.raw 1 4 1\n")),
                    "multi-file data");
  expect_open_error(write("t19.nrrd", "NRRD0004\ntype: uchar\n" + std::string(3 << 20, 'z')),
                    "impossibly long");
  // A missing .nrrd is NotFound.
  auto missing = open_volume(path("none.nrrd"), RawOptions{});
  ASSERT_FALSE(missing.ok());
  EXPECT_TRUE(missing.status().IsNotFound());
}

TEST_F(ReaderTest, NrrdTruncatedGzipFailsAtTheReadThatHitsIt) {
  const Dims3 d{64, 64, 16};
  auto v = pattern<uint8_t>(static_cast<size_t>(d.count()), 2);
  std::string gz = gzip_bytes(bytes_of(v.data(), v.size()));
  std::string p = write("cut.nrrd", nrrd_header("uchar", d, "gzip", "") + "\n" + gz.substr(0, gz.size() / 2));
  auto r = open_volume(p, RawOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();  // a gzip stream's length is known only by decoding it
  std::vector<uint8_t> buf(static_cast<size_t>(d.count()));
  Status first_error;
  int64_t z = 0;
  for (; z < d.z; ++z) {
    first_error = (*r)->read_planes(z, 1, buf.data() + z * 64 * 64);
    if (!first_error.ok()) break;
  }
  ASSERT_FALSE(first_error.ok());
  EXPECT_GT(z, 2);   // the first planes are intact (random bytes barely compress)
  EXPECT_LT(z, 14);  // and the failure is where the data ends
  EXPECT_TRUE(first_error.IsCorruption()) << first_error.ToString();
  EXPECT_NE(first_error.message().find("truncated"), std::string::npos) << first_error.message();
  EXPECT_EQ(0, std::memcmp(buf.data(), v.data(), static_cast<size_t>(z * 64 * 64)));

  // Damaged (not truncated) deflate data is also Corruption, not a crash.
  std::string bad = gz;
  for (size_t i = 40; i < 80; ++i) bad[i] = static_cast<char>(bad[i] ^ 0x5a);
  std::string pb = write("bad.nrrd", nrrd_header("uchar", d, "gzip", "") + "\n" + bad);
  auto b = open_volume(pb, RawOptions{});
  ASSERT_TRUE(b.ok());
  Status s;
  read_all<uint8_t>(**b, 16, &s);
  EXPECT_TRUE(s.IsCorruption()) << s.ToString();
}

// ---- NIfTI ----

// scl_slope 2 and scl_inter -7 are present but deliberately not applied by the reader.
std::string nifti_header(Dims3 d, int ndim, int16_t datatype, int16_t bitpix, float vox_offset,
                         bool big, const float pixdim[3], int nt = 1) {
  testing::NiftiHeader n;
  n.ndim = ndim;
  n.dims[0] = static_cast<int>(d.x), n.dims[1] = static_cast<int>(d.y), n.dims[2] = static_cast<int>(d.z), n.dims[3] = nt;
  n.datatype = datatype, n.bitpix = bitpix, n.vox_offset = vox_offset, n.big_endian = big;
  n.pixdim[0] = pixdim[0], n.pixdim[1] = pixdim[1], n.pixdim[2] = pixdim[2];
  n.slope = 2.0f, n.inter = -7.0f;
  return testing::nifti_header(n);
}

TEST_F(ReaderTest, Ch2SampleMatchesZlibFromVoxOffset) {
  std::string p = kSamples + "/ch2.nii.gz";
  ASSERT_TRUE(fs::exists(p)) << "run scripts/fetch-samples.sh";
  auto r = open_volume(p, RawOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const auto& info = (*r)->info();
  EXPECT_EQ(info.dims, (Dims3{181, 217, 181}));
  EXPECT_EQ(info.dtype, DataType::kU8);
  EXPECT_EQ(info.format, "nifti");
  EXPECT_NEAR(info.spacing.x, 1.0, 1e-6);
  Status s;
  auto got = read_all<uint8_t>(**r, 16, &s);
  ASSERT_TRUE(s.ok()) << s.ToString();

  // The same bytes straight from zlib.
  gzFile gz = gzopen(p.c_str(), "rb");
  ASSERT_NE(gz, nullptr);
  std::string all;
  char buf[1 << 16];
  int n;
  while ((n = gzread(gz, buf, sizeof buf)) > 0) all.append(buf, static_cast<size_t>(n));
  gzclose(gz);
  float vox_offset;
  std::memcpy(&vox_offset, all.data() + 108, 4);
  const size_t off = static_cast<size_t>(vox_offset);
  ASSERT_GE(all.size(), off + got.size());
  uint64_t sum_reader = 0, sum_zlib = 0;
  for (size_t i = 0; i < got.size(); ++i) {
    sum_reader = sum_reader * 1099511628211ull + got[i];
    sum_zlib = sum_zlib * 1099511628211ull + static_cast<uint8_t>(all[off + i]);
  }
  EXPECT_EQ(sum_reader, sum_zlib);
  EXPECT_EQ(0, std::memcmp(got.data(), all.data() + off, got.size()));
  int64_t nonzero = 0;
  for (uint8_t v : got) nonzero += v != 0;
  EXPECT_GT(nonzero, got.size() / 4);  // a brain, not an empty volume
}

// A hand-built NIfTI-2 header (offsets from nifti2.h): 540 bytes, 64-bit dims, doubles.
std::string nifti2_header(Dims3 d, int16_t datatype, int16_t bitpix, int64_t vox_offset, bool big,
                          const double pixdim[3], double slope, double inter) {
  std::string h(static_cast<size_t>(vox_offset), '\0');
  auto put = [&](size_t off, const void* v, size_t n) {
    std::string b(static_cast<const char*>(v), n);
    if (big) std::reverse(b.begin(), b.end());
    h.replace(off, n, b);
  };
  int32_t sz = 540;
  put(0, &sz, 4);
  h.replace(4, 8, std::string("n+2\0\r\n\032\n", 8));
  put(12, &datatype, 2);
  put(14, &bitpix, 2);
  int64_t dim[8] = {3, d.x, d.y, d.z, 1, 1, 1, 1};
  for (int i = 0; i < 8; ++i) put(16 + 8 * i, &dim[i], 8);
  double pd[8] = {1, pixdim[0], pixdim[1], pixdim[2], 1, 1, 1, 1};
  for (int i = 0; i < 8; ++i) put(104 + 8 * i, &pd[i], 8);
  put(168, &vox_offset, 8);
  put(176, &slope, 8);
  put(184, &inter, 8);
  int32_t units = 2;  // xyzt_units: mm
  put(500, &units, 4);
  return h;
}

TEST_F(ReaderTest, Nifti2FilesBothEndiansWithScaling) {
  // Dims past NIfTI-1's 32767 need NIfTI-2; a thin slab keeps the test small.
  const Dims3 d{40000, 2, 3};
  const double px[3] = {0.5, 0.25, 3.0};
  auto i16 = pattern<int16_t>(static_cast<size_t>(d.count()), 31);
  std::string p = write("be2.nii", nifti2_header(d, 4, 16, 544, true, px, 0.5, 10) + big_endian_bytes(i16));
  auto r = open_volume(p, RawOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ((*r)->info().dims, d);
  EXPECT_EQ((*r)->info().dtype, DataType::kI16);
  EXPECT_DOUBLE_EQ((*r)->info().spacing.x, 0.5);
  EXPECT_DOUBLE_EQ((*r)->info().spacing.z, 3.0);
  EXPECT_DOUBLE_EQ((*r)->info().scale_slope, 0.5);
  EXPECT_DOUBLE_EQ((*r)->info().scale_inter, 10);
  Status s;
  EXPECT_EQ(read_all<int16_t>(**r, 1, &s), i16);
  ASSERT_TRUE(s.ok()) << s.ToString();

  auto u8 = pattern<uint8_t>(static_cast<size_t>(d.count()), 32);
  std::string pz = write("le2.nii.gz", gzip_bytes(nifti2_header(d, 2, 8, 544, false, px, 0, 0) +
                                                  bytes_of(u8.data(), u8.size())));
  auto z = open_volume(pz, RawOptions{});
  ASSERT_TRUE(z.ok()) << z.status().ToString();
  EXPECT_EQ((*z)->info().scale_slope, 1) << "slope 0: no scaling";
  EXPECT_EQ(read_all<uint8_t>(**z, 3, &s), u8);

  std::string bad = nifti2_header(d, 2, 8, 544, false, px, 0, 0) + bytes_of(u8.data(), u8.size());
  bad.replace(4, 3, "xyz");
  expect_open_error(write("bad2.nii", bad), "without the NIfTI-2 magic");
  expect_open_error(write("short2.nii", bad.substr(0, 400)), "ends inside the 540-byte NIfTI-2 header");

  // niftiio's NIfTI-2 conversion walks dim[2..dim[0]] without bounding dim[0] and ran off
  // its stack (SIGSEGV; fuzz_readers, kept in fuzz/regressions): dim[0] is checked first,
  // in both headers and both byte orders.
  for (const bool big : {false, true}) {
    std::string wild = nifti2_header(d, 2, 8, 544, big, px, 0, 0) + bytes_of(u8.data(), u8.size());
    const int64_t ndim = int64_t{1} << 40;
    std::string b(reinterpret_cast<const char*>(&ndim), 8);
    if (big) std::reverse(b.begin(), b.end());
    wild.replace(16, 8, b);
    expect_open_error(write("wild2.nii", wild), "dim[0] (the number of dimensions) is 1099511627776, not 1 to 7");
    EXPECT_FALSE(count_time_steps(path("wild2.nii")).ok());
  }
  const float px1[3] = {1, 1, 1};
  std::string wild1 = nifti_header({2, 2, 2}, 8, 2, 8, 352, false, px1) + std::string(8, '\0');
  expect_open_error(write("wild1.nii", wild1), "dim[0] (the number of dimensions) is 8, not 1 to 7");
}

TEST_F(ReaderTest, NiftiWrittenFilesBothEndiansNoScaling) {
  const Dims3 d{6, 5, 4};
  const float px[3] = {0.8f, 0.9f, 2.5f};
  auto i16 = pattern<int16_t>(static_cast<size_t>(d.count()), 21);
  std::string p = write("be.nii", nifti_header(d, 3, 4, 16, 352, true, px) + big_endian_bytes(i16));
  auto r = open_volume(p, RawOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ((*r)->info().dtype, DataType::kI16);
  EXPECT_NEAR((*r)->info().spacing.z, 2.5, 1e-6);
  Status s;
  EXPECT_EQ(read_all<int16_t>(**r, 2, &s), i16);  // stored values: scl_slope 2 not applied
  ASSERT_TRUE(s.ok()) << s.ToString();

  auto f32 = pattern<float>(static_cast<size_t>(d.count()), 22);
  std::string pz = write("le.nii.gz", gzip_bytes(nifti_header(d, 3, 16, 32, 400, false, px) +
                                                 bytes_of(f32.data(), f32.size() * 4)));
  auto z = open_volume(pz, RawOptions{});
  ASSERT_TRUE(z.ok()) << z.status().ToString();
  auto got = read_all<float>(**z, 4, &s);
  ASSERT_TRUE(s.ok()) << s.ToString();
  EXPECT_EQ(0, std::memcmp(got.data(), f32.data(), f32.size() * 4));

  auto u16 = pattern<uint16_t>(static_cast<size_t>(d.count()), 23);
  std::string pu = write("u.nii", nifti_header(d, 3, 512, 16, 352, false, px) + bytes_of(u16.data(), u16.size() * 2));
  auto u = open_volume(pu, RawOptions{});
  ASSERT_TRUE(u.ok()) << u.status().ToString();
  EXPECT_EQ((*u)->info().dtype, DataType::kU16);
  EXPECT_EQ(read_all<uint16_t>(**u, 4, &s), u16);
}

// DT_INT8, DT_UINT32, DT_INT32, DT_FLOAT64 in both byte orders: the values as in the file.
template <typename T>
void check_nifti_type(ReaderTest* t, int16_t datatype, DataType want, bool big) {
  const Dims3 d{6, 5, 4};
  const float px[3] = {1, 1, 1};
  auto v = pattern<T>(static_cast<size_t>(d.count()), 31);
  const std::string name = std::string("t") + std::to_string(datatype) + (big ? "be" : "le") + ".nii";
  std::string p = t->write(name, nifti_header(d, 3, datatype, static_cast<int16_t>(8 * sizeof(T)), 352, big, px) +
                                     (big ? big_endian_bytes(v) : bytes_of(v.data(), v.size() * sizeof(T))));
  auto r = open_volume(p, RawOptions{});
  ASSERT_TRUE(r.ok()) << name << ": " << r.status().ToString();
  EXPECT_EQ((*r)->info().dtype, want) << name;
  Status s;
  auto got = read_all<T>(**r, 3, &s);
  ASSERT_TRUE(s.ok()) << s.ToString();
  EXPECT_EQ(0, std::memcmp(got.data(), v.data(), v.size() * sizeof(T))) << name;
}

TEST_F(ReaderTest, NiftiWiderAndSignedByteTypes) {
  for (bool big : {false, true}) {
    check_nifti_type<int8_t>(this, 256, DataType::kI8, big);
    check_nifti_type<uint32_t>(this, 768, DataType::kU32, big);
    check_nifti_type<int32_t>(this, 8, DataType::kI32, big);
    check_nifti_type<double>(this, 64, DataType::kF64, big);
  }
}

// The qform and sform come out as the file gives them (codes > 0 only).
TEST_F(ReaderTest, NiftiOrientationIsRead) {
  const Dims3 d{6, 5, 4};
  const float px[3] = {1, 1, 1};
  const std::string data(240, '\3');
  std::string h = nifti_header(d, 3, 2, 8, 352, false, px);
  const int16_t code = 2;  // aligned
  h.replace(254, 2, std::string(reinterpret_cast<const char*>(&code), 2));
  const float srow[12] = {-1, 0, 0, 10, 0, 1, 0, -5, 0, 0, 1, 3};
  h.replace(280, 48, std::string(reinterpret_cast<const char*>(srow), 48));
  auto flipped = open_volume(write("flip.nii", h + data), RawOptions{});
  ASSERT_TRUE(flipped.ok()) << flipped.status().ToString();
  const Orientation& o = (*flipped)->info().orientation;
  EXPECT_EQ(o.sform_code, 2);
  EXPECT_EQ(o.qform_code, 0);
  EXPECT_TRUE(o.uses_sform());
  const std::array<double, 16> want = {-1, 0, 0, 10, 0, 1, 0, -5, 0, 0, 1, 3, 0, 0, 0, 1};
  EXPECT_EQ(o.voxel_to_world(), want);
  EXPECT_TRUE((*flipped)->info().warnings.empty());
  // --spacing rescales the axes to the voxel size given, keeping the rotation and voxel 0's
  // position, so that the store's placement and its spacing agree; and says so.
  RawOptions spaced;
  spaced.spacing = Vec3{2, 3, 0.5};
  auto rescaled = open_volume(path("flip.nii"), spaced);
  ASSERT_TRUE(rescaled.ok()) << rescaled.status().ToString();
  const std::array<double, 16> want_scaled = {-2, 0, 0, 10, 0, 3, 0, -5, 0, 0, 0.5, 3, 0, 0, 0, 1};
  EXPECT_EQ((*rescaled)->info().orientation.voxel_to_world(), want_scaled);
  EXPECT_NEAR((*rescaled)->info().spacing.y, 3, 0);
  ASSERT_EQ((*rescaled)->info().warnings.size(), 1u);
  EXPECT_NE((*rescaled)->info().warnings[0].find("--spacing 2x3x0.5 replaces the voxel size"), std::string::npos)
      << (*rescaled)->info().warnings[0];
  // The same spacing as the header's: nothing to say.
  spaced.spacing = Vec3{1, 1, 1};
  auto same = open_volume(path("flip.nii"), spaced);
  ASSERT_TRUE(same.ok());
  EXPECT_EQ((*same)->info().orientation.voxel_to_world(), want);
  EXPECT_TRUE((*same)->info().warnings.empty());
  auto none = open_volume(write("none.nii", nifti_header(d, 3, 2, 8, 352, false, px) + data), RawOptions{});
  ASSERT_TRUE(none.ok()) << none.status().ToString();
  EXPECT_FALSE((*none)->info().orientation.present());
}

TEST_F(ReaderTest, NiftiBadInputs) {
  const Dims3 d{6, 5, 4};
  const float px[3] = {1, 1, 1};
  const std::string data(240, '\3');
  expect_open_error(write("trunc.nii", nifti_header(d, 3, 2, 8, 352, false, px) + data.substr(0, 100)),
                    "truncated: file is 452 bytes, but the header's 6x5x4 u8 from vox_offset 352 needs 472");
  expect_open_error(write("complex.nii", nifti_header(d, 3, 32, 64, 352, false, px) + data + data + data + data +
                                             data + data + data + data),
                    "is not supported (int8, uint8, int16, uint16, int32, uint32, float32, float64)");
  expect_open_error(write("4d.nii", nifti_header(d, 4, 2, 8, 352, false, px, 3) + data + data + data),
                    "a 4-D NIfTI of 3 time steps: `voltree import` makes a time series of it");
  expect_open_error(write("short.nii", std::string(100, '\0')), "ends inside the 348-byte NIfTI-1 header");
  {
    // A raw file's options on a NIfTI are refused, not ignored.
    const std::string ok = write("ok.nii", nifti_header(d, 3, 2, 8, 352, false, px) + data);
    RawOptions skip;
    skip.header_bytes = 100;
    auto r = open_volume(ok, skip);
    ASSERT_FALSE(r.ok());
    EXPECT_NE(r.status().message().find("--header-bytes and --big-endian are for raw files; this NIfTI file"),
              std::string::npos) << r.status().ToString();
    RawOptions series;
    series.dicom_series = "1.2.3";
    r = open_volume(ok, series);
    ASSERT_FALSE(r.ok());
    EXPECT_NE(r.status().message().find("--series picks a series of a DICOM folder"), std::string::npos);
  }
  // A negative or NaN vox_offset: niftiio reads from byte 348, the voxels shifted by the
  // extension bytes; refused instead (found importing ch2 with byte 108 set to -100).
  for (const float off : {-100.0f, std::nanf("")}) {
    std::string h = nifti_header(d, 3, 2, 8, 352, false, px);
    h.replace(108, 4, std::string(reinterpret_cast<const char*>(&off), 4));
    expect_open_error(write("badoff.nii", h + data),
                      std::string("vox_offset ") + (std::isnan(off) ? "nan" : "-100") +
                          " is not an offset past the 348-byte NIfTI-1 header");
  }
  const double px2[3] = {1, 1, 1};
  std::string n2 = nifti2_header(d, 2, 8, 544, false, px2, 0, 0);
  n2.replace(168, 8, std::string(8, '\0'));
  expect_open_error(write("n2off.nii", n2 + data), "vox_offset 0 lies inside the 540-byte NIfTI-2 header");
  std::string garbage(600, '\x7f');
  expect_open_error(write("garbage.nii", garbage), "not a NIfTI file");
  std::string no_magic = nifti_header(d, 3, 2, 8, 352, false, px) + data;
  no_magic.replace(344, 4, std::string(4, '\0'));
  expect_open_error(write("analyze.nii", no_magic), "no NIfTI-1 magic");
  expect_open_error(write("g.nii.gz", gzip_bytes(std::string(20, 'q'))), "ends inside the 348-byte");
  auto missing = open_volume(path("none.nii.gz"), RawOptions{});
  ASSERT_FALSE(missing.ok());
  EXPECT_TRUE(missing.status().IsNotFound());

  // A truncated .nii.gz opens (its length is unknown until decoded) and fails at the read.
  const Dims3 big{64, 64, 32};
  auto v = pattern<uint8_t>(static_cast<size_t>(big.count()), 4);
  std::string gz = gzip_bytes(nifti_header(big, 3, 2, 8, 352, false, px) + bytes_of(v.data(), v.size()));
  std::string pc = write("cut.nii.gz", gz.substr(0, gz.size() * 3 / 4));
  auto r = open_volume(pc, RawOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  Status s;
  read_all<uint8_t>(**r, 4, &s);
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(s.IsCorruption()) << s.ToString();
  EXPECT_NE(s.message().find("truncated"), std::string::npos) << s.message();
}

}  // namespace
}  // namespace voltree
