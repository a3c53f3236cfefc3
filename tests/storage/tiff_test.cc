// TIFF stacks (storage/reader_tiff.cc): stacks written with libtiff from a crop of the CT
// sample, as one multi-page file or a folder of numbered files, in strips and tiles, each
// compression and byte order, read back bit-identically; ImageJ's spacing is used; colour,
// mixed pages, damaged files and hyperstacks are clear errors.
#include <tiffio.h>
#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <fstream>

#include "storage/volume_reader.h"
#include "storage_test_util.h"

namespace voltree {
namespace {

namespace fs = std::filesystem;
using testing::samples_dir;
using testing::TempDir;

constexpr int kW = 100, kH = 90, kD = 12;  // odd sizes: partial strips and tiles

std::vector<int16_t> ct_crop() { return testing::ct_crop(70, 80, 50, kW, kH, kD); }

struct TiffSpec {
  TiffSpec(uint16_t bits_, uint16_t format_, uint16_t compression_ = COMPRESSION_NONE, uint16_t predictor_ = 0,
           uint32_t tile_ = 0, uint32_t rows_per_strip_ = 7, std::string mode_ = "w")
      : bits(bits_), format(format_), compression(compression_), predictor(predictor_), tile(tile_),
        rows_per_strip(rows_per_strip_), mode(std::move(mode_)) {}
  uint16_t bits, format, compression, predictor;
  uint32_t tile;            // 0: strips
  uint32_t rows_per_strip;  // strips
  std::string mode;         // "wb": big-endian
  std::string description;  // ImageJ metadata, if any
  float xres = 0;
  uint16_t samples = 1;
};

// Writes planes [z0, z1) of `planes` (each kW * kH values of spec.bits) as the pages of path.
void write_tiff(const std::string& path, const std::vector<char>& planes, const TiffSpec& spec, int z0, int z1) {
  TIFF* t = TIFFOpen(path.c_str(), spec.mode.c_str());
  ASSERT_NE(t, nullptr) << path;
  const size_t vs = spec.bits / 8, plane = static_cast<size_t>(kW) * kH * vs;
  for (int z = z0; z < z1; ++z) {
    TIFFSetField(t, TIFFTAG_IMAGEWIDTH, kW);
    TIFFSetField(t, TIFFTAG_IMAGELENGTH, kH);
    TIFFSetField(t, TIFFTAG_BITSPERSAMPLE, spec.bits);
    TIFFSetField(t, TIFFTAG_SAMPLEFORMAT, spec.format);
    TIFFSetField(t, TIFFTAG_SAMPLESPERPIXEL, spec.samples);
    TIFFSetField(t, TIFFTAG_PHOTOMETRIC, spec.samples == 3 ? PHOTOMETRIC_RGB : PHOTOMETRIC_MINISBLACK);
    TIFFSetField(t, TIFFTAG_PLANARCONFIG, PLANARCONFIG_CONTIG);
    TIFFSetField(t, TIFFTAG_COMPRESSION, spec.compression);
    if (spec.predictor) TIFFSetField(t, TIFFTAG_PREDICTOR, spec.predictor);
    if (spec.xres > 0) {
      TIFFSetField(t, TIFFTAG_XRESOLUTION, spec.xres);
      TIFFSetField(t, TIFFTAG_YRESOLUTION, spec.xres);
    }
    if (!spec.description.empty() && z == z0) TIFFSetField(t, TIFFTAG_IMAGEDESCRIPTION, spec.description.c_str());
    if (spec.samples == 3) {
      std::vector<uint8_t> rgb(static_cast<size_t>(kW) * kH * 3, 7);
      TIFFSetField(t, TIFFTAG_ROWSPERSTRIP, kH);
      ASSERT_GE(TIFFWriteEncodedStrip(t, 0, rgb.data(), static_cast<tmsize_t>(rgb.size())), 0);
    } else if (spec.tile) {
      TIFFSetField(t, TIFFTAG_TILEWIDTH, spec.tile);
      TIFFSetField(t, TIFFTAG_TILELENGTH, spec.tile);
      std::vector<char> tile(static_cast<size_t>(spec.tile) * spec.tile * vs, 0);
      for (uint32_t y0 = 0; y0 < kH; y0 += spec.tile) {
        for (uint32_t x0 = 0; x0 < kW; x0 += spec.tile) {
          std::fill(tile.begin(), tile.end(), 0);
          for (uint32_t y = y0; y < std::min<uint32_t>(kH, y0 + spec.tile); ++y)
            std::memcpy(tile.data() + (y - y0) * spec.tile * vs, planes.data() + z * plane + (y * kW + x0) * vs,
                        std::min<size_t>(spec.tile, kW - x0) * vs);
          ASSERT_GE(TIFFWriteTile(t, tile.data(), x0, y0, 0, 0), 0);
        }
      }
    } else {
      TIFFSetField(t, TIFFTAG_ROWSPERSTRIP, spec.rows_per_strip);
      for (uint32_t y = 0; y < kH; ++y) {
        std::vector<char> row(planes.begin() + z * plane + y * kW * vs, planes.begin() + z * plane + (y + 1) * kW * vs);
        ASSERT_GE(TIFFWriteScanline(t, row.data(), y, 0), 0);
      }
    }
    ASSERT_TRUE(TIFFWriteDirectory(t));
  }
  TIFFClose(t);
}

std::vector<char> read_all(VolumeReader& r) {
  const Dims3 d = r.info().dims;
  std::vector<char> v(static_cast<size_t>(d.count()) * dtype_size(r.info().dtype));
  Status s = r.read_planes(0, d.z, v.data());
  EXPECT_TRUE(s.ok()) << s.ToString();
  return v;
}

class TiffStack : public ::testing::Test {
 protected:
  void SetUp() override {
    const std::vector<int16_t> crop = ct_crop();
    ASSERT_FALSE(crop.empty()) << "the CT sample is missing: run scripts/fetch-samples.sh";
    i16_.assign(reinterpret_cast<const char*>(crop.data()), reinterpret_cast<const char*>(crop.data() + crop.size()));
    for (int16_t v : crop) {
      const uint16_t u = static_cast<uint16_t>(v + 1024);
      u16_.append(reinterpret_cast<const char*>(&u), 2);
      u8_.push_back(static_cast<char>(std::clamp((v + 1024) / 16, 0, 255)));
      const float f = static_cast<float>(v) * 0.25f;
      f32_.append(reinterpret_cast<const char*>(&f), 4);
      const int8_t s8 = static_cast<int8_t>(std::clamp(v / 16, -128, 127));
      i8_.push_back(static_cast<char>(s8));
      const uint32_t u32 = static_cast<uint32_t>(v + 32768) * 65536u + 4321u;  // the whole u32 range
      u32_.append(reinterpret_cast<const char*>(&u32), 4);
      const int32_t i = static_cast<int32_t>(v) * 65536 - 7;
      i32_.append(reinterpret_cast<const char*>(&i), 4);
      const double d = static_cast<double>(v) * 1e-3 + 1e6;
      f64_.append(reinterpret_cast<const char*>(&d), 8);
    }
  }
  std::string path(const std::string& name) { return tmp_.path() + "/" + name; }
  std::vector<char> bytes(const std::string& s) { return std::vector<char>(s.begin(), s.end()); }
  std::string i16_, u16_, u8_, f32_, i8_, u32_, i32_, f64_;
  TempDir tmp_;
};

TEST_F(TiffStack, MultiPageFilesReadBackBitIdentically) {
  struct Case {
    const char* name;
    TiffSpec spec;
    DataType dtype;
    const std::string* data;
  };
  const Case cases[] = {
      {"i16 strips", TiffSpec(16, SAMPLEFORMAT_INT, COMPRESSION_NONE, 0, 0, 7), DataType::kI16, &i16_},
      {"i16 big-endian", TiffSpec(16, SAMPLEFORMAT_INT, COMPRESSION_NONE, 0, 0, 7, "wb"), DataType::kI16, &i16_},
      {"u16 LZW tiles", TiffSpec(16, SAMPLEFORMAT_UINT, COMPRESSION_LZW, PREDICTOR_HORIZONTAL, 48), DataType::kU16, &u16_},
      {"u8 deflate strips", TiffSpec(8, SAMPLEFORMAT_UINT, COMPRESSION_ADOBE_DEFLATE, 0, 0, 13), DataType::kU8, &u8_},
      {"u8 packbits tiles", TiffSpec(8, SAMPLEFORMAT_UINT, COMPRESSION_PACKBITS, 0, 32), DataType::kU8, &u8_},
      {"f32 deflate float predictor", TiffSpec(32, SAMPLEFORMAT_IEEEFP, COMPRESSION_ADOBE_DEFLATE, PREDICTOR_FLOATINGPOINT, 0, 5),
       DataType::kF32, &f32_},
      {"i8 strips", TiffSpec(8, SAMPLEFORMAT_INT, COMPRESSION_NONE, 0, 0, 9), DataType::kI8, &i8_},
      {"u32 LZW strips", TiffSpec(32, SAMPLEFORMAT_UINT, COMPRESSION_LZW, PREDICTOR_HORIZONTAL, 0, 11), DataType::kU32, &u32_},
      {"i32 big-endian tiles", TiffSpec(32, SAMPLEFORMAT_INT, COMPRESSION_NONE, 0, 32, 7, "wb"), DataType::kI32, &i32_},
      // (Debian 12's libtiff does not round-trip big-endian files with the floating-point
      // predictor, f32 neither, by its own read of its own write: hence two f64 cases.)
      {"f64 deflate float predictor", TiffSpec(64, SAMPLEFORMAT_IEEEFP, COMPRESSION_ADOBE_DEFLATE,
                                               PREDICTOR_FLOATINGPOINT, 0, 5),
       DataType::kF64, &f64_},
      {"f64 big-endian tiles", TiffSpec(64, SAMPLEFORMAT_IEEEFP, COMPRESSION_NONE, 0, 16, 7, "wb"), DataType::kF64, &f64_},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    const std::string file = path(std::string(c.name) + ".tif");
    write_tiff(file, bytes(*c.data), c.spec, 0, kD);
    auto r = open_volume(file, RawOptions{});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    EXPECT_EQ((*r)->info().format, "tiff");
    EXPECT_EQ((*r)->info().dims, (Dims3{kW, kH, kD}));
    EXPECT_EQ((*r)->info().dtype, c.dtype);
    EXPECT_TRUE(read_all(**r) == bytes(*c.data)) << "voxels differ";
  }
}

TEST_F(TiffStack, AFolderOfNumberedFilesIsReadInNumberOrder) {
  fs::create_directories(path("seq"));
  for (int z = 0; z < kD; ++z) {
    // slice_1 .. slice_12: in name order slice_10 would come before slice_2.
    write_tiff(path("seq/slice_" + std::to_string(z + 1) + ".tif"), bytes(u16_),
               TiffSpec(16, SAMPLEFORMAT_UINT, COMPRESSION_ADOBE_DEFLATE), z, z + 1);
  }
  std::ofstream(path("seq/notes.txt")) << "not an image\n";
  auto r = open_volume(path("seq"), RawOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ((*r)->info().dims, (Dims3{kW, kH, kD}));
  EXPECT_EQ((*r)->info().files.size(), static_cast<size_t>(kD));
  EXPECT_TRUE(read_all(**r) == bytes(u16_));
  ASSERT_FALSE((*r)->info().warnings.empty()) << "no spacing in the files: said so";
  EXPECT_NE((*r)->info().warnings[0].find("--spacing"), std::string::npos);

  // Imported: the store reconstructs the same voxels.
  ASSERT_TRUE(testing::import_file(path("seq"), RawOptions{}, path("seq.voltree")).ok());
  auto s = Store::Open(path("seq.voltree"));
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_TRUE(testing::reconstruct_level(**s, (*s)->layout().leaf_level()) == bytes(u16_));

  // A volume of another kind beside them: which is meant cannot be told (the TIFFs were
  // taken and the other left unsaid).
  std::ofstream(path("seq/other.nrrd")) << "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n"
                                         << std::string(8, '\0');
  r = open_volume(path("seq"), RawOptions{});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("holds TIFF images and 1 NIfTI/NRRD volumes"), std::string::npos)
      << r.status().ToString();
}

// A folder whose numbering skips (s000, s001, s002, s005) was read as 4 planes in a row:
// refused, naming the gap. A steady step (every other slice) is a stack.
TEST_F(TiffStack, AFolderWhoseNumbersSkipIsRefused) {
  fs::create_directories(path("gap"));
  fs::create_directories(path("even"));
  const int numbers[] = {0, 1, 2, 5};
  for (int i = 0; i < 4; ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "s%03d.tif", numbers[i]);
    write_tiff(path("gap/") + name, bytes(u16_), TiffSpec(16, SAMPLEFORMAT_UINT, COMPRESSION_NONE), i, i + 1);
    std::snprintf(name, sizeof name, "s%03d.tif", 2 * i);
    write_tiff(path("even/") + name, bytes(u16_), TiffSpec(16, SAMPLEFORMAT_UINT, COMPRESSION_NONE), i, i + 1);
  }
  auto r = open_volume(path("gap"), RawOptions{});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("skip from s002.tif to s005.tif (2 slices missing)"), std::string::npos)
      << r.status().ToString();
  auto e = open_volume(path("even"), RawOptions{});
  ASSERT_TRUE(e.ok()) << e.status().ToString();
  EXPECT_EQ((*e)->info().dims.z, 4);
  // A last number that is not the slice's (the same in every name) says nothing.
  fs::create_directories(path("v2"));
  for (int i = 0; i < 4; ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "s%03d_v2.tif", 3 * i);
    write_tiff(path("v2/") + name, bytes(u16_), TiffSpec(16, SAMPLEFORMAT_UINT, COMPRESSION_NONE), i, i + 1);
  }
  auto v2 = open_volume(path("v2"), RawOptions{});
  ASSERT_TRUE(v2.ok()) << v2.status().ToString();
  EXPECT_EQ((*v2)->info().dims.z, 4);
}

TEST_F(TiffStack, ImageJSpacingIsUsedInMillimetres) {
  TiffSpec spec(16, SAMPLEFORMAT_INT);
  spec.description = "ImageJ=1.53t\nimages=12\nslices=12\nunit=micron\nspacing=2.5\nloop=false\n";
  spec.xres = 2;  // pixels per micron: 0.5 um
  write_tiff(path("ij.tif"), bytes(i16_), spec, 0, kD);
  auto r = open_volume(path("ij.tif"), RawOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const Vec3 s = (*r)->info().spacing;
  EXPECT_NEAR(s.x, 0.0005, 1e-12);
  EXPECT_NEAR(s.y, 0.0005, 1e-12);
  EXPECT_NEAR(s.z, 0.0025, 1e-12);
  EXPECT_TRUE((*r)->info().warnings.empty());

  RawOptions given;
  given.spacing = Vec3{1, 2, 3};
  r = open_volume(path("ij.tif"), given);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ((*r)->info().spacing.z, 3);

  // A spacing that is not one (nan, negative) is not used, and said so.
  for (const char* bad : {"nan", "-3"}) {
    TiffSpec odd(16, SAMPLEFORMAT_INT);
    odd.description = std::string("ImageJ=1.53t\nimages=12\nslices=12\nunit=micron\nspacing=") + bad + "\n";
    write_tiff(path("odd.tif"), bytes(i16_), odd, 0, kD);
    r = open_volume(path("odd.tif"), RawOptions{});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    EXPECT_EQ((*r)->info().spacing.z, 1) << bad;
    ASSERT_EQ((*r)->info().warnings.size(), 1u) << bad;
    EXPECT_NE((*r)->info().warnings[0].find(std::string("spacing=") + bad + " is not a spacing"), std::string::npos)
        << (*r)->info().warnings[0];
  }
}

TEST_F(TiffStack, WhatIsNotOneGreyVolumeIsAClearError) {
  // Colour.
  TiffSpec rgb(8, SAMPLEFORMAT_UINT);
  rgb.samples = 3;
  write_tiff(path("rgb.tif"), bytes(u8_), rgb, 0, 2);
  auto r = open_volume(path("rgb.tif"), RawOptions{});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("samples per pixel"), std::string::npos) << r.status().ToString();

  // A hyperstack of two channels.
  TiffSpec hyper(16, SAMPLEFORMAT_INT);
  hyper.description = "ImageJ=1.53t\nimages=12\nchannels=2\nslices=6\n";
  write_tiff(path("hyper.tif"), bytes(i16_), hyper, 0, kD);
  r = open_volume(path("hyper.tif"), RawOptions{});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("2 channels"), std::string::npos) << r.status().ToString();

  // A page of another type in a folder.
  fs::create_directories(path("mixed"));
  write_tiff(path("mixed/a1.tif"), bytes(i16_), TiffSpec(16, SAMPLEFORMAT_INT), 0, 1);
  write_tiff(path("mixed/a2.tif"), bytes(u8_), TiffSpec(8, SAMPLEFORMAT_UINT), 1, 2);
  r = open_volume(path("mixed"), RawOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  std::vector<char> planes(static_cast<size_t>(kW) * kH * 2 * 2);
  Status s = (*r)->read_planes(0, 2, planes.data());
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.message().find("not one volume"), std::string::npos) << s.ToString();

  // A file cut short: an error, never a crash.
  write_tiff(path("cut.tif"), bytes(u16_), TiffSpec(16, SAMPLEFORMAT_UINT, COMPRESSION_NONE, 0, 0, 7, "wb"), 0, kD);
  fs::resize_file(path("cut.tif"), fs::file_size(path("cut.tif")) / 2);
  r = open_volume(path("cut.tif"), RawOptions{});
  bool read_whole = r.ok();
  if (r.ok()) {
    std::vector<char> all(static_cast<size_t>((*r)->info().dims.count()) * 2);
    read_whole = (*r)->read_planes(0, (*r)->info().dims.z, all.data()).ok();
  }
  EXPECT_FALSE(read_whole) << "half a file read as a whole stack";
}

}  // namespace
}  // namespace voltree
