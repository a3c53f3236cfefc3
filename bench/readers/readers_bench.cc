// Writes the CT sample as the inputs users have (a DICOM series, raw and JPEG-LS; a
// multi-page TIFF; a folder of deflate TIFFs) and times reading each through
// open_volume, against the same bytes as raw. The whole `voltree import` of each is
// timed by run.sh.
//
// usage: voltree_bench_readers CRANIUM.RAW OUT_DIR [--repeat N] [--write-only]
#include <gdcmAttribute.h>
#include <gdcmImageChangeTransferSyntax.h>
#include <gdcmImageWriter.h>
#include <gdcmTrace.h>
#include <tiffio.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <vector>

#include "storage/volume_reader.h"

namespace fs = std::filesystem;
using namespace voltree;

namespace {

constexpr int kW = 256, kH = 256, kD = 108;
constexpr double kPixel = 0.957, kSlice = 1.5;

bool write_dicom(const std::string& dir, const std::vector<int16_t>& ct, gdcm::TransferSyntax::TSType syntax) {
  fs::create_directories(dir);
  for (int z = 0; z < kD; ++z) {
    std::vector<uint16_t> px(kW * kH);
    for (int i = 0; i < kW * kH; ++i) px[i] = static_cast<uint16_t>(ct[static_cast<size_t>(z) * kW * kH + i] + 1024);
    gdcm::SmartPointer<gdcm::Image> im = new gdcm::Image;
    im->SetNumberOfDimensions(2);
    im->SetDimension(0, kW);
    im->SetDimension(1, kH);
    im->SetPixelFormat(gdcm::PixelFormat(1, 16, 16, 15, 0));
    im->SetPhotometricInterpretation(gdcm::PhotometricInterpretation::MONOCHROME2);
    im->SetTransferSyntax(gdcm::TransferSyntax::ExplicitVRLittleEndian);
    gdcm::DataElement pixels(gdcm::Tag(0x7fe0, 0x0010));
    pixels.SetByteValue(reinterpret_cast<const char*>(px.data()), static_cast<uint32_t>(px.size() * 2));
    im->SetDataElement(pixels);
    for (int a = 0; a < 3; ++a) im->SetSpacing(a, a < 2 ? kPixel : kSlice);
    im->SetOrigin(2, z * kSlice);
    const double cosines[6] = {1, 0, 0, 0, 1, 0};
    im->SetDirectionCosines(cosines);
    im->SetIntercept(-1024);
    im->SetSlope(1);
    gdcm::ImageChangeTransferSyntax change;
    change.SetTransferSyntax(syntax);
    change.SetInput(*im);
    if (!change.Change()) return false;
    gdcm::ImageWriter w;
    w.SetImage(change.GetOutput());
    gdcm::DataSet& ds = w.GetFile().GetDataSet();
    gdcm::Attribute<0x0008, 0x0016> sop;
    sop.SetValue("1.2.840.10008.5.1.4.1.1.2");
    ds.Replace(sop.GetAsDataElement());
    gdcm::Attribute<0x0020, 0x000e> series;
    series.SetValue("1.2.826.0.1.3680043.2.1125.7");
    ds.Replace(series.GetAsDataElement());
    const std::string name = dir + "/IM" + std::to_string(z);
    w.SetFileName(name.c_str());
    if (!w.Write()) return false;
  }
  return true;
}

bool write_tiff_pages(TIFF* t, const std::vector<int16_t>& ct, int z0, int z1, uint16_t compression) {
  for (int z = z0; z < z1; ++z) {
    TIFFSetField(t, TIFFTAG_IMAGEWIDTH, kW);
    TIFFSetField(t, TIFFTAG_IMAGELENGTH, kH);
    TIFFSetField(t, TIFFTAG_BITSPERSAMPLE, 16);
    TIFFSetField(t, TIFFTAG_SAMPLEFORMAT, SAMPLEFORMAT_INT);
    TIFFSetField(t, TIFFTAG_SAMPLESPERPIXEL, 1);
    TIFFSetField(t, TIFFTAG_PHOTOMETRIC, PHOTOMETRIC_MINISBLACK);
    TIFFSetField(t, TIFFTAG_COMPRESSION, compression);
    if (compression != COMPRESSION_NONE) TIFFSetField(t, TIFFTAG_PREDICTOR, PREDICTOR_HORIZONTAL);
    TIFFSetField(t, TIFFTAG_ROWSPERSTRIP, 16);
    for (int s = 0; s < kH / 16; ++s) {
      if (TIFFWriteEncodedStrip(t, s, const_cast<int16_t*>(ct.data() + (static_cast<size_t>(z) * kH + s * 16) * kW),
                                16 * kW * 2) < 0)
        return false;
    }
    if (!TIFFWriteDirectory(t)) return false;
  }
  return true;
}

double read_seconds(const std::string& path, const RawOptions& raw, int repeat) {
  double best = 1e30;
  for (int r = 0; r < repeat; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    auto v = open_volume(path, raw);
    if (!v.ok()) {
      std::fprintf(stderr, "%s: %s\n", path.c_str(), v.status().ToString().c_str());
      return -1;
    }
    std::vector<char> planes(static_cast<size_t>((*v)->info().dims.count()) * dtype_size((*v)->info().dtype));
    const int64_t nz = (*v)->info().dims.z;
    for (int64_t z = 0; z < nz; z += 8) {
      const int64_t n = std::min<int64_t>(8, nz - z);
      if (!(*v)->read_planes(z, n, planes.data() + z * kW * kH * dtype_size((*v)->info().dtype)).ok()) return -1;
    }
    best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  return best;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"DICOM and TIFF inputs of the CT against the same bytes raw: writes them, times reading them."};
  std::string raw_path, out;
  int repeat = 5;
  bool write_only = false;
  app.add_option("CRANIUM", raw_path, "the CT sample as raw i16 256x256x108")->required();
  app.add_option("OUT", out, "folder for the inputs")->required();
  app.add_option("--repeat", repeat, "best of N reads");
  app.add_flag("--write-only", write_only, "write the inputs, time nothing");
  CLI11_PARSE(app, argc, argv);
  gdcm::Trace::SetWarning(false);

  std::vector<int16_t> ct(static_cast<size_t>(kW) * kH * kD);
  std::ifstream f(raw_path, std::ios::binary);
  f.read(reinterpret_cast<char*>(ct.data()), static_cast<std::streamsize>(ct.size() * 2));
  if (!f) return std::fprintf(stderr, "%s: cannot read 256x256x108 i16\n", raw_path.c_str()), 1;
  fs::create_directories(out);
  fs::copy_file(raw_path, out + "/ct.raw", fs::copy_options::overwrite_existing);
  if (!write_dicom(out + "/dicom-raw", ct, gdcm::TransferSyntax::ExplicitVRLittleEndian) ||
      !write_dicom(out + "/dicom-jpegls", ct, gdcm::TransferSyntax::JPEGLSLossless))
    return std::fprintf(stderr, "writing DICOM failed\n"), 1;
  TIFF* t = TIFFOpen((out + "/ct.tif").c_str(), "w");
  if (!t || !write_tiff_pages(t, ct, 0, kD, COMPRESSION_NONE)) return std::fprintf(stderr, "writing TIFF failed\n"), 1;
  TIFFClose(t);
  fs::create_directories(out + "/tiff-deflate");
  for (int z = 0; z < kD; ++z) {
    TIFF* s = TIFFOpen((out + "/tiff-deflate/slice" + std::to_string(z + 1) + ".tif").c_str(), "w");
    if (!s || !write_tiff_pages(s, ct, z, z + 1, COMPRESSION_ADOBE_DEFLATE)) return 1;
    TIFFClose(s);
  }
  if (write_only) return 0;

  RawOptions raw;
  raw.dims = Dims3{kW, kH, kD};
  raw.dtype = DataType::kI16;
  struct Input {
    const char* name;
    std::string path;
    RawOptions opt;
    bool files;  // a folder of TIFFs: decoded on a thread per core unless told one (DICOM: always one)
  };
  RawOptions serial;
  serial.decode_threads = 1;
  const Input inputs[] = {{"raw", out + "/ct.raw", raw, false},
                          {"dicom, explicit VR LE (108 files)", out + "/dicom-raw", {}, false},
                          {"dicom, JPEG-LS lossless (108 files)", out + "/dicom-jpegls", {}, false},
                          {"tiff, one multi-page file", out + "/ct.tif", {}, false},
                          {"tiff, 108 deflate files", out + "/tiff-deflate", {}, true}};
  const double mb = static_cast<double>(kW) * kH * kD * 2 / 1e6;
  double base = 0;
  std::printf("| input | read s, 1 thread (best of %d) | MB/s | vs raw | read s, a thread per core | MB/s | vs raw |\n"
              "|---|---|---|---|---|---|---|\n",
              repeat);
  for (const Input& in : inputs) {
    const double s1 = read_seconds(in.path, in.files ? serial : in.opt, repeat);
    const double sn = in.files ? read_seconds(in.path, in.opt, repeat) : s1;
    if (s1 < 0 || sn < 0) return 1;
    if (base == 0) base = s1;
    std::printf("| %s | %.4f | %.0f | %.1fx | %.4f | %.0f | %.1fx |\n", in.name, s1, mb / s1, s1 / base, sn, mb / sn,
                sn / base);
  }
  return 0;
}
