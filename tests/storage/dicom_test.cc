// DICOM series (storage/reader_dicom.cc): series written with GDCM from a crop of the CT
// sample, in every lossless transfer syntax scanners use, read back bit-identically; the
// slice order comes from the positions, the spacing and scaling from the headers; gaps,
// mixed orientations and mixed series are clear errors.
#include <gdcmAttribute.h>
#include <gdcmImageChangeTransferSyntax.h>
#include <gdcmImageWriter.h>
#include <gdcmTrace.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>

#include "storage/dicom_structure.h"
#include "storage/volume_reader.h"
#include "storage_test_util.h"

namespace voltree {
namespace {

namespace fs = std::filesystem;
using testing::samples_dir;
using testing::TempDir;

// The crop: x, y in [64, 192), planes [40, 64) of the CT head (256x256x108 i16).
constexpr int kX0 = 64, kY0 = 64, kZ0 = 40, kW = 128, kH = 128, kD = 24;
constexpr double kPixel = 0.957, kSlice = 1.5;

std::vector<int16_t> ct_crop() { return testing::ct_crop(kX0, kY0, kZ0, kW, kH, kD); }

struct SeriesSpec {
  std::string uid = "1.2.826.0.1.3680043.2.1125.1";
  gdcm::TransferSyntax::TSType syntax = gdcm::TransferSyntax::ExplicitVRLittleEndian;
  gdcm::PixelFormat format{1, 16, 16, 15, 0};  // samples, allocated, stored, high bit, signed
  double intercept = -1024;
  int first = 0, count = kD;  // planes of the crop
  std::string prefix = "IM";
  // Row direction; the column direction is (0, 1, 0).
  double row[3] = {1, 0, 0};
  // The value stored for crop voxel v (HU): by default v + 1024, unsigned, intercept -1024.
  std::function<uint16_t(int16_t)> store = [](int16_t v) { return static_cast<uint16_t>(v + 1024); };
  // 32 bits allocated: the value stored for crop voxel v.
  std::function<uint32_t(int16_t)> store32;
};

// Writes one file per plane, named so that their name order is not the plane order.
void write_series(const std::string& dir, const std::vector<int16_t>& crop, const SeriesSpec& spec) {
  gdcm::Trace::SetWarning(false);
  fs::create_directories(dir);
  for (int k = 0; k < spec.count; ++k) {
    const int z = spec.first + k;
    std::string px;
    for (int i = 0; i < kW * kH; ++i) {
      const int16_t v = crop[static_cast<size_t>(z) * kW * kH + i];
      if (spec.format.GetBitsAllocated() == 32) {
        const uint32_t w = spec.store32(v);
        px.append(reinterpret_cast<const char*>(&w), 4);
      } else {
        const uint16_t w = spec.store(v);
        px.append(reinterpret_cast<const char*>(&w), 2);
      }
    }
    gdcm::SmartPointer<gdcm::Image> im = new gdcm::Image;
    im->SetNumberOfDimensions(2);
    im->SetDimension(0, kW);
    im->SetDimension(1, kH);
    im->SetPixelFormat(spec.format);
    im->SetPhotometricInterpretation(gdcm::PhotometricInterpretation::MONOCHROME2);
    im->SetTransferSyntax(gdcm::TransferSyntax::ExplicitVRLittleEndian);
    gdcm::DataElement pixels(gdcm::Tag(0x7fe0, 0x0010));
    pixels.SetByteValue(px.data(), static_cast<uint32_t>(px.size()));
    im->SetDataElement(pixels);
    im->SetSpacing(0, kPixel);
    im->SetSpacing(1, kPixel);
    im->SetSpacing(2, kSlice);
    im->SetOrigin(0, kX0 * kPixel);
    im->SetOrigin(1, kY0 * kPixel);
    im->SetOrigin(2, -200 + (kZ0 + z) * kSlice);
    const double cosines[6] = {spec.row[0], spec.row[1], spec.row[2], 0, 1, 0};
    im->SetDirectionCosines(cosines);
    im->SetIntercept(spec.intercept);
    im->SetSlope(1);
    gdcm::ImageChangeTransferSyntax change;
    change.SetTransferSyntax(spec.syntax);
    change.SetInput(*im);
    ASSERT_TRUE(change.Change()) << "GDCM cannot encode " << gdcm::TransferSyntax(spec.syntax).GetString();
    gdcm::ImageWriter w;
    w.SetImage(change.GetOutput());
    gdcm::DataSet& ds = w.GetFile().GetDataSet();
    gdcm::Attribute<0x0008, 0x0016> sop;
    sop.SetValue("1.2.840.10008.5.1.4.1.1.2");  // CT Image Storage
    ds.Replace(sop.GetAsDataElement());
    gdcm::Attribute<0x0020, 0x000e> series;
    series.SetValue(spec.uid);
    ds.Replace(series.GetAsDataElement());
    gdcm::Attribute<0x0008, 0x0060> modality;
    modality.SetValue("CT");
    ds.Replace(modality.GetAsDataElement());
    const std::string name = dir + "/" + spec.prefix + std::to_string((k * 7) % spec.count + 1000 * (k % 2));
    w.SetFileName(name.c_str());
    ASSERT_TRUE(w.Write()) << name;
  }
}

std::vector<uint16_t> read_all(VolumeReader& r) {
  const Dims3 d = r.info().dims;
  std::vector<uint16_t> v(static_cast<size_t>(d.count()));
  EXPECT_TRUE(r.read_planes(0, d.z, v.data()).ok());
  return v;
}

class DicomSeries : public ::testing::Test {
 protected:
  void SetUp() override {
    crop_ = ct_crop();
    ASSERT_FALSE(crop_.empty()) << "the CT sample is missing: run scripts/fetch-samples.sh";
  }
  std::string dir(const std::string& name) { return tmp_.path() + "/" + name; }
  std::vector<int16_t> crop_;
  TempDir tmp_;
};

TEST_F(DicomSeries, EveryLosslessTransferSyntaxReadsBackBitIdentically) {
  for (auto syntax : {gdcm::TransferSyntax::ExplicitVRLittleEndian, gdcm::TransferSyntax::ImplicitVRLittleEndian,
                      gdcm::TransferSyntax::JPEGLosslessProcess14_1, gdcm::TransferSyntax::JPEGLSLossless,
                      gdcm::TransferSyntax::JPEG2000Lossless, gdcm::TransferSyntax::RLELossless}) {
    const std::string name = gdcm::TransferSyntax(syntax).GetString();
    SCOPED_TRACE(name);
    SeriesSpec spec;
    spec.syntax = syntax;
    const std::string d = dir(std::to_string(static_cast<int>(syntax)));
    write_series(d, crop_, spec);
    // What GDCM wrote passes the structure check GDCM's reading is guarded by.
    Result<reader::DicomStructure> structure = reader::check_dicom_structure(d + "/IM1001");
    ASSERT_TRUE(structure.ok()) << structure.status().ToString();
    EXPECT_TRUE(structure->preamble);
    EXPECT_EQ(structure->transfer_syntax, name);
    EXPECT_GT(structure->elements, 20);
    auto r = open_volume(d, RawOptions{});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    const VolumeInfo& info = (*r)->info();
    EXPECT_EQ(info.format, "dicom");
    EXPECT_EQ(info.dims, (Dims3{kW, kH, kD}));
    EXPECT_EQ(info.dtype, DataType::kU16);
    EXPECT_NEAR(info.spacing.x, kPixel, 1e-9);
    EXPECT_NEAR(info.spacing.y, kPixel, 1e-9);
    EXPECT_NEAR(info.spacing.z, kSlice, 1e-6) << "from the positions";
    EXPECT_EQ(info.scale_slope, 1);
    EXPECT_EQ(info.scale_inter, -1024);
    EXPECT_EQ(info.files.size(), static_cast<size_t>(kD));
    const std::vector<uint16_t> got = read_all(**r);
    size_t bad = 0;
    for (size_t i = 0; i < got.size(); ++i) bad += got[i] != static_cast<uint16_t>(crop_[i] + 1024);
    EXPECT_EQ(bad, 0u) << "voxels that differ from the CT";
  }
}

TEST_F(DicomSeries, SignedPixelsWithBitsAboveBitsStoredAreSignExtended) {
  SeriesSpec spec;
  spec.format = gdcm::PixelFormat(1, 16, 13, 12, 1);  // 13-bit signed: -4096..4095
  spec.intercept = 0;
  // Bits 13..15 hold junk (an overlay, say), which must not reach the volume.
  spec.store = [](int16_t v) { return static_cast<uint16_t>((static_cast<uint16_t>(v) & 0x1fff) | 0xa000); };
  write_series(dir("signed"), crop_, spec);
  auto r = open_volume(dir("signed"), RawOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ((*r)->info().dtype, DataType::kI16);
  const std::vector<uint16_t> got = read_all(**r);
  size_t bad = 0;
  for (size_t i = 0; i < got.size(); ++i) bad += static_cast<int16_t>(got[i]) != crop_[i];
  EXPECT_EQ(bad, 0u);
}

TEST_F(DicomSeries, ThirtyTwoBitPixelsReadAsU32AndI32BitIdentically) {
  for (const bool is_signed : {false, true}) {
    SCOPED_TRACE(is_signed ? "signed" : "unsigned");
    SeriesSpec spec;
    spec.format = gdcm::PixelFormat(1, 32, 32, 31, is_signed ? 1 : 0);
    spec.intercept = 0;
    // Past 16 bits both ways: the high half carries the CT, the low half a pattern.
    spec.store32 = [is_signed](int16_t v) {
      return is_signed ? static_cast<uint32_t>(static_cast<int32_t>(v) * 65536 - 3)
                       : static_cast<uint32_t>(v + 32768) * 65536u + 5u;
    };
    const std::string d = dir(is_signed ? "i32" : "u32");
    write_series(d, crop_, spec);
    auto r = open_volume(d, RawOptions{});
    ASSERT_TRUE(r.ok()) << r.status().ToString();
    EXPECT_EQ((*r)->info().dtype, is_signed ? DataType::kI32 : DataType::kU32);
    std::vector<uint32_t> got(static_cast<size_t>((*r)->info().dims.count()));
    ASSERT_TRUE((*r)->read_planes(0, (*r)->info().dims.z, got.data()).ok());
    size_t bad = 0;
    for (size_t i = 0; i < got.size(); ++i) bad += got[i] != spec.store32(crop_[i]);
    EXPECT_EQ(bad, 0u);
  }
}

// Image Orientation / Position become the volume's world placement (an sform of code 1,
// scanner), LPS turned to RAS; a series whose rows run along -x is placed mirrored.
TEST_F(DicomSeries, OrientationAndPositionBecomeTheWorldPlacement) {
  SeriesSpec spec;
  write_series(dir("axial"), crop_, spec);
  auto r = open_volume(dir("axial"), RawOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  const Orientation& o = (*r)->info().orientation;
  EXPECT_EQ(o.sform_code, 1);
  const std::array<double, 16> want = {-kPixel, 0, 0, -kX0 * kPixel, 0, -kPixel, 0, -kY0 * kPixel,
                                       0, 0, kSlice, -200 + kZ0 * kSlice, 0, 0, 0, 1};
  for (int i = 0; i < 16; ++i) EXPECT_NEAR(o.sform[static_cast<size_t>(i)], want[static_cast<size_t>(i)], 1e-6) << i;
  spec.row[0] = -1;
  spec.uid += ".2";
  write_series(dir("mirrored"), crop_, spec);
  auto m = open_volume(dir("mirrored"), RawOptions{});
  ASSERT_TRUE(m.ok()) << m.status().ToString();
  EXPECT_NEAR(m->get()->info().orientation.sform[0], kPixel, 1e-6);  // rows towards -x (R): +x in RAS
}

TEST_F(DicomSeries, AMissingSliceIsAnError) {
  SeriesSpec spec;
  write_series(dir("gap"), crop_, spec);
  // The file of plane 11 (k = 11: (11 * 7) % 24 + 1000).
  ASSERT_TRUE(fs::remove(dir("gap") + "/IM1005"));
  auto r = open_volume(dir("gap"), RawOptions{});
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Status::Code::kInvalidArgument);
  EXPECT_NE(r.status().message().find("a slice is missing"), std::string::npos) << r.status().ToString();
}

TEST_F(DicomSeries, AVaryingOrientationIsAnError) {
  SeriesSpec a;
  a.count = 12;
  write_series(dir("tilt"), crop_, a);
  SeriesSpec b;
  b.first = 12;
  b.count = 12;
  b.prefix = "JM";
  b.row[0] = std::cos(0.2), b.row[2] = std::sin(0.2);
  write_series(dir("tilt"), crop_, b);
  auto r = open_volume(dir("tilt"), RawOptions{});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("orientation varies"), std::string::npos) << r.status().ToString();
}

TEST_F(DicomSeries, SeveralSeriesAreListedAndOneIsChosen) {
  SeriesSpec a;
  write_series(dir("two"), crop_, a);
  SeriesSpec b;
  b.uid = "1.2.826.0.1.3680043.2.1125.2";
  b.first = 4;
  b.count = 10;
  b.prefix = "SCOUT";
  write_series(dir("two"), crop_, b);

  auto r = open_volume(dir("two"), RawOptions{});
  ASSERT_FALSE(r.ok());
  const std::string m = r.status().message();
  EXPECT_NE(m.find("holds 2 series"), std::string::npos) << m;
  EXPECT_NE(m.find(a.uid + " (24 slices, 128x128, CT)"), std::string::npos) << m;
  EXPECT_NE(m.find(b.uid + " (10 slices"), std::string::npos) << m;

  RawOptions pick;
  pick.dicom_series = b.uid;
  r = open_volume(dir("two"), pick);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ((*r)->info().dims.z, 10);
  const std::vector<uint16_t> got = read_all(**r);
  EXPECT_EQ(got[0], static_cast<uint16_t>(crop_[4 * kW * kH] + 1024)) << "plane 4 of the crop comes first";

  // One file of a series stands for its series.
  r = open_volume(dir("two") + "/SCOUT0", RawOptions{});
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ((*r)->info().dims.z, 10);

  pick.dicom_series = "1.2.3";
  r = open_volume(dir("two"), pick);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Status::Code::kNotFound);
}

TEST_F(DicomSeries, ImportsAsAStoreWithTheScalingAndReconstructsBitExactly) {
  SeriesSpec spec;
  spec.syntax = gdcm::TransferSyntax::JPEGLSLossless;
  write_series(dir("ct"), crop_, spec);
  ASSERT_TRUE(testing::import_file(dir("ct"), RawOptions{}, dir("ct.voltree")).ok());
  auto s = Store::Open(dir("ct.voltree"));
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  const StoreMeta& m = (*s)->meta();
  EXPECT_EQ(m.dims, (Dims3{kW, kH, kD}));
  EXPECT_EQ(m.scale_inter, -1024);
  EXPECT_NEAR(m.spacing.z, kSlice, 1e-6);
  std::vector<uint16_t> expected(crop_.size());
  for (size_t i = 0; i < crop_.size(); ++i) expected[i] = static_cast<uint16_t>(crop_[i] + 1024);
  const std::vector<char> got = testing::reconstruct_level(**s, (*s)->layout().leaf_level());
  ASSERT_EQ(got.size(), expected.size() * 2);
  EXPECT_EQ(std::memcmp(got.data(), expected.data(), got.size()), 0);
}

// Where in `file` the element `tag` (explicit VR little endian: group, element, as bytes)
// starts; npos when absent.
size_t find_element(const std::string& file, uint16_t group, uint16_t element, const char* vr) {
  const char tag[6] = {static_cast<char>(group & 0xff), static_cast<char>(group >> 8),
                       static_cast<char>(element & 0xff), static_cast<char>(element >> 8), vr[0], vr[1]};
  return file.find(std::string(tag, 6), 132);
}

std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}
void spit(const std::string& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary | std::ios::trunc) << bytes;
}

// GDCM allocates an element's declared length before it reads the value (a 300-byte file
// made it allocate 1.78 GB, fuzz_readers): a length past the end of the file is found
// first, and the file named, whatever the element.
TEST_F(DicomSeries, ALengthPastTheEndOfTheFileIsCorruptionNotAnAllocation) {
  SeriesSpec spec;
  write_series(dir("long"), crop_, spec);
  const std::string victim = dir("long") + "/IM1005";
  std::string bytes = slurp(victim);
  const size_t at = find_element(bytes, 0x7fe0, 0x0010, "OW");
  ASSERT_NE(at, std::string::npos) << "the pixel data element";
  const uint32_t huge = 0x7ffffff0u;
  std::memcpy(&bytes[at + 8], &huge, 4);  // tag, VR, 2 reserved bytes, then the length
  spit(victim, bytes);
  auto r = open_volume(dir("long"), RawOptions{});
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Status::Code::kCorruption) << r.status().ToString();
  EXPECT_NE(r.status().message().find("IM1005"), std::string::npos) << r.status().ToString();
  EXPECT_NE(r.status().message().find("(7FE0,0010) at byte " + std::to_string(at) + " declares 2147483632 bytes"),
            std::string::npos)
      << r.status().ToString();

  // The same in a 2-byte length (Modality, "CT"), and a slice cut short: each names the file.
  write_series(dir("short"), crop_, spec);
  const std::string cut = dir("short") + "/IM1003";
  bytes = slurp(cut);
  spit(cut, bytes.substr(0, bytes.size() / 2));
  r = open_volume(dir("short"), RawOptions{});
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Status::Code::kCorruption) << r.status().ToString();
  EXPECT_NE(r.status().message().find("IM1003"), std::string::npos) << r.status().ToString();
  EXPECT_NE(r.status().message().find("are left in the file"), std::string::npos) << r.status().ToString();

  spit(cut, bytes);
  const size_t modality = find_element(bytes, 0x0008, 0x0060, "CS");
  ASSERT_NE(modality, std::string::npos);
  bytes[modality + 6] = '\xff';
  bytes[modality + 7] = '\xff';
  spit(cut, bytes);
  EXPECT_EQ(reader::check_dicom_structure(cut).status().code(), Status::Code::kCorruption);
}

// Sequences nest (items hold data sets that hold sequences): depth is bounded, and an
// undefined-length sequence must end.
TEST_F(DicomSeries, SequencesMustEndAndNestAtMostSixtyFourDeep) {
  // A bare data set (no preamble) in implicit VR little endian: (0008,1115) of undefined
  // length, holding items of undefined length, 70 deep, delimited at the end.
  auto u16le = [](std::string& s, uint16_t v) { s.push_back(static_cast<char>(v & 0xff)), s.push_back(static_cast<char>(v >> 8)); };
  auto u32le = [&](std::string& s, uint32_t v) { u16le(s, v & 0xffff), u16le(s, v >> 16); };
  auto nested = [&](int depth, bool terminated) {
    std::string s;
    u16le(s, 0x0008), u16le(s, 0x0005), u32le(s, 10), s += "ISO_IR 100";
    for (int i = 0; i < depth; ++i) {
      u16le(s, 0x0008), u16le(s, 0x1115), u32le(s, 0xffffffffu);  // sequence, undefined length
      u16le(s, 0xfffe), u16le(s, 0xe000), u32le(s, 0xffffffffu);  // item, undefined length
    }
    for (int i = 0; i < depth && terminated; ++i) {
      u16le(s, 0xfffe), u16le(s, 0xe00d), u32le(s, 0);  // item delimiter
      u16le(s, 0xfffe), u16le(s, 0xe0dd), u32le(s, 0);  // sequence delimiter
    }
    return s;
  };
  const std::string f = dir("nested.dcm");
  spit(f, nested(8, true));
  Result<reader::DicomStructure> ok = reader::check_dicom_structure(f);
  ASSERT_TRUE(ok.ok()) << ok.status().ToString();
  EXPECT_FALSE(ok->preamble);
  EXPECT_EQ(ok->elements, 1 + 8 * 4);
  spit(f, nested(8, false));
  EXPECT_NE(reader::check_dicom_structure(f).status().message().find("without its delimiter"), std::string::npos);
  spit(f, nested(70, true));
  EXPECT_NE(reader::check_dicom_structure(f).status().message().find("deeper than 64"), std::string::npos);

  // A sequence in the file meta group: GDCM asserts on it (an abort; fuzz_readers).
  std::string meta(128, '\0');
  meta += "DICM";
  u16le(meta, 0x0002), u16le(meta, 0x0010), meta += "SQ", u16le(meta, 0), u32le(meta, 4), meta += "1.2\0";
  spit(f, meta + nested(1, true));
  EXPECT_NE(reader::check_dicom_structure(f).status().message().find("is a sequence (SQ)"), std::string::npos)
      << reader::check_dicom_structure(f).status().ToString();
}

// GDCM reads a file meta group in implicit VR when its first element's VR is not one it
// knows, and aborts where an element of it runs past the end of the file (fuzz_readers): the
// walk reads the group the same way.
TEST_F(DicomSeries, AnImplicitFileMetaGroupIsWalkedAsGdcmReadsIt) {
  auto u16le = [](std::string& s, uint16_t v) { s.push_back(static_cast<char>(v & 0xff)), s.push_back(static_cast<char>(v >> 8)); };
  auto u32le = [&](std::string& s, uint32_t v) { u16le(s, v & 0xffff), u16le(s, v >> 16); };
  const std::string uid = "1.2.840.10008.1.2";  // implicit VR little endian, even length
  std::string implicit_meta(128, '\0');
  implicit_meta += "DICM";
  u16le(implicit_meta, 0x0002), u16le(implicit_meta, 0x0000), u32le(implicit_meta, 4), u32le(implicit_meta, 8 + 18);
  u16le(implicit_meta, 0x0002), u16le(implicit_meta, 0x0010), u32le(implicit_meta, 18), implicit_meta += uid + '\0';
  std::string data_set;
  u16le(data_set, 0x0008), u16le(data_set, 0x0060), u32le(data_set, 2), data_set += "CT";
  const std::string f = dir("implicit-meta.dcm");
  spit(f, implicit_meta + data_set);
  Result<reader::DicomStructure> ok = reader::check_dicom_structure(f);
  ASSERT_TRUE(ok.ok()) << ok.status().ToString();
  EXPECT_EQ(ok->transfer_syntax, uid);
  EXPECT_EQ(ok->elements, 1);

  // The fuzzer's case: the group length's VR bytes read "SN", no VR, so the group is implicit
  // and those bytes are the low half of a 4-byte length far past the end of the file.
  std::string bogus(128, '\0');
  bogus += "DICM";
  u16le(bogus, 0x0002), u16le(bogus, 0x0000), bogus += "SN", u16le(bogus, 0x0052);
  spit(f, bogus + std::string(100, 'x'));
  Result<reader::DicomStructure> bad = reader::check_dicom_structure(f);
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.status().code(), Status::Code::kCorruption);
  EXPECT_NE(bad.status().message().find("declares 5394003 bytes"), std::string::npos) << bad.status().ToString();

  // Past the meta group, a VR GDCM does not know but can print is UN: a 4-byte length.
  std::string explicit_meta(128, '\0');
  explicit_meta += "DICM";
  const std::string ex_uid = "1.2.840.10008.1.2.1";  // explicit VR little endian
  u16le(explicit_meta, 0x0002), u16le(explicit_meta, 0x0010), explicit_meta += "UI";
  u16le(explicit_meta, static_cast<uint16_t>(ex_uid.size() + 1)), explicit_meta += ex_uid + '\0';
  std::string unknown;  // (the first element's VR decides the data set's syntax: a known one)
  u16le(unknown, 0x0008), u16le(unknown, 0x0060), unknown += "CS", u16le(unknown, 2), unknown += "CT";
  u16le(unknown, 0x0009), u16le(unknown, 0x0010), unknown += "sn", u16le(unknown, 0), u32le(unknown, 6), unknown += "abcdef";
  spit(f, explicit_meta + unknown);
  ok = reader::check_dicom_structure(f);
  ASSERT_TRUE(ok.ok()) << ok.status().ToString();
  EXPECT_EQ(ok->elements, 2);
}

TEST_F(DicomSeries, AFolderWithoutImagesIsAnError) {
  fs::create_directories(dir("empty"));
  std::ofstream(dir("empty") + "/README.txt") << "not DICOM\n";
  auto r = open_volume(dir("empty"), RawOptions{});
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("no DICOM image"), std::string::npos) << r.status().ToString();
}

}  // namespace
}  // namespace voltree
