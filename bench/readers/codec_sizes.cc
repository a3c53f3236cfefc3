// The lossless image codecs a store is measured against (issue 19 item 5): JPEG-LS (CharLS)
// and JPEG 2000 (OpenJPEG), both through GDCM, coding a volume slice by slice as a DICOM
// series would hold it. Prints one line per codec: the bytes of the coded slices (the
// fragments, no DICOM header) and raw / that. Neither keeps random access per block or a
// multiresolution tree; the store keeps both.
//
// usage: voltree_bench_codecs VOLUME [--dims XxYxZ --type T]   (any input voltree import reads)
#include <gdcmImage.h>
#include <gdcmImageChangeTransferSyntax.h>
#include <gdcmSequenceOfFragments.h>
#include <gdcmTrace.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <vector>

#include "storage/volume_reader.h"

using namespace voltree;

int main(int argc, char** argv) {
  CLI::App app{"JPEG-LS and JPEG 2000 lossless sizes of a volume, slice by slice (GDCM)."};
  std::string path, dims, type;
  app.add_option("VOLUME", path, "a volume file")->required();
  app.add_option("--dims", dims, "raw: XxYxZ");
  app.add_option("--type", type, "raw: u8|u16|i16");
  CLI11_PARSE(app, argc, argv);
  gdcm::Trace::SetWarning(false);
  RawOptions raw;
  if (!dims.empty()) raw.dims = parse_dims(dims);
  if (!type.empty()) raw.dtype = parse_dtype(type);
  auto r = open_volume(path, raw);
  if (!r.ok()) return std::fprintf(stderr, "%s\n", r.status().ToString().c_str()), 1;
  const VolumeInfo info = (*r)->info();
  const size_t vs = dtype_size(info.dtype);
  if (info.dtype == DataType::kF32) return std::fprintf(stderr, "f32: no lossless JPEG-LS / JPEG 2000\n"), 1;
  const size_t plane = static_cast<size_t>(info.dims.x * info.dims.y) * vs;
  std::vector<char> all(plane * static_cast<size_t>(info.dims.z));
  if (!(*r)->read_planes(0, info.dims.z, all.data()).ok()) return 1;
  const gdcm::PixelFormat format = info.dtype == DataType::kU8    ? gdcm::PixelFormat(1, 8, 8, 7, 0)
                                   : info.dtype == DataType::kU16 ? gdcm::PixelFormat(1, 16, 16, 15, 0)
                                                                  : gdcm::PixelFormat(1, 16, 16, 15, 1);
  const double raw_bytes = static_cast<double>(all.size());
  std::printf("%s: %s %s, %.0f raw bytes\n", path.c_str(), info.dims.ToString().c_str(), dtype_name(info.dtype), raw_bytes);
  for (auto [name, syntax] : {std::pair{"JPEG-LS lossless (CharLS)", gdcm::TransferSyntax::JPEGLSLossless},
                              std::pair{"JPEG 2000 lossless (OpenJPEG)", gdcm::TransferSyntax::JPEG2000Lossless}}) {
    uint64_t coded = 0;
    const auto t0 = std::chrono::steady_clock::now();
    for (int64_t z = 0; z < info.dims.z; ++z) {
      // GDCM objects are reference counted: the change holds its input through a SmartPointer.
      gdcm::SmartPointer<gdcm::Image> im = new gdcm::Image;
      im->SetNumberOfDimensions(2);
      im->SetDimension(0, static_cast<unsigned>(info.dims.x));
      im->SetDimension(1, static_cast<unsigned>(info.dims.y));
      im->SetPixelFormat(format);
      im->SetPhotometricInterpretation(gdcm::PhotometricInterpretation::MONOCHROME2);
      im->SetTransferSyntax(gdcm::TransferSyntax::ExplicitVRLittleEndian);
      gdcm::DataElement pixels(gdcm::Tag(0x7fe0, 0x0010));
      pixels.SetByteValue(all.data() + static_cast<size_t>(z) * plane, static_cast<uint32_t>(plane));
      im->SetDataElement(pixels);
      gdcm::ImageChangeTransferSyntax change;
      change.SetTransferSyntax(syntax);
      change.SetInput(*im);
      if (!change.Change()) return std::fprintf(stderr, "%s: slice %lld does not encode\n", name, static_cast<long long>(z)), 1;
      const gdcm::SequenceOfFragments* f = change.GetOutput().GetDataElement().GetSequenceOfFragments();
      if (!f) return 1;
      coded += f->ComputeByteLength();
    }
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::printf("  %-30s %10llu bytes  %.2fx  (encode %.2f s)\n", name, static_cast<unsigned long long>(coded),
                raw_bytes / static_cast<double>(coded), s);
  }
  return 0;
}
