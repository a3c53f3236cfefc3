// DICOM series (GDCM): a folder of single-frame slices, or one slice file standing for its
// series. The slices are ordered by Image Position (Patient) along the slice normal (the
// cross product of the Image Orientation (Patient) axes), the z spacing comes from those
// positions (Slice Thickness is not the spacing), and Rescale Slope / Intercept become the
// volume's scaling, as for NIfTI: voxels are stored as in the files. Any transfer syntax
// GDCM decodes is read (raw, JPEG lossless, JPEG-LS, JPEG 2000, RLE). A folder of several
// series is listed and one is chosen with RawOptions::dicom_series (`--series UID`).
//
// Built as the module libvoltree_dicom.so, loaded on the first DICOM input
// (storage/reader_dicom_loader.cc): linked into a program, GDCM's dictionaries are built at
// every start (~70 ms, for `voltree info` as much as for an import of DICOM).
#include <gdcmImageReader.h>
#include <gdcmScanner.h>
#include <gdcmTag.h>
#include <gdcmTrace.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>
#include <sstream>
#include <type_traits>

#include "storage/dicom_structure.h"
#include "storage/reader_stream.h"

namespace voltree::reader {
namespace {

namespace fs = std::filesystem;

const gdcm::Tag kSeriesUid(0x0020, 0x000e), kPosition(0x0020, 0x0032), kOrientation(0x0020, 0x0037),
    kRows(0x0028, 0x0010), kColumns(0x0028, 0x0011), kPixelSpacing(0x0028, 0x0030),
    kSamples(0x0028, 0x0002), kBitsAllocated(0x0028, 0x0100), kBitsStored(0x0028, 0x0101),
    kPixelRepresentation(0x0028, 0x0103), kSlope(0x0028, 0x1053), kIntercept(0x0028, 0x1052),
    kFrames(0x0028, 0x0008), kModality(0x0008, 0x0060), kDescription(0x0008, 0x103e),
    kPhotometric(0x0028, 0x0004);

using Vec = std::array<double, 3>;

std::string trim(const char* s) {
  std::string t = s ? s : "";
  while (!t.empty() && (t.back() == ' ' || t.back() == '\0')) t.pop_back();
  while (!t.empty() && t.front() == ' ') t.erase(t.begin());
  return t;
}

// A multi-valued decimal string ("1.5\-20\30"): its values, or none when one does not parse.
std::vector<double> decimals(const std::string& s) {
  std::vector<double> v;
  std::stringstream in(s);
  std::string part;
  while (std::getline(in, part, '\\')) {
    char* end = nullptr;
    const std::string p = trim(part.c_str());
    const double d = std::strtod(p.c_str(), &end);
    if (p.empty() || end != p.c_str() + p.size() || !std::isfinite(d)) return {};
    v.push_back(d);
  }
  return v;
}

Vec cross(const Vec& a, const Vec& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
double dot(const Vec& a, const Vec& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

// What one slice's header says, as far as the volume needs it.
struct Slice {
  std::string file;
  Vec position{};
  std::vector<double> orientation;  // 6 values: row direction, column direction
  double along = 0;                 // position along the slice normal
};

struct SeriesScan {
  std::string uid, modality, description;
  std::vector<Slice> slices;
};

std::string first(const gdcm::Scanner& s, const std::string& file, const gdcm::Tag& t) {
  return trim(s.GetValue(file.c_str(), t));
}

// The DICOM files under dir (recursively; DICOMDIR and hidden files skipped), sorted.
Result<std::vector<std::string>> list_files(const std::string& dir) {
  std::vector<std::string> files;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(dir, fs::directory_options::skip_permission_denied, ec);
       !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (!name.empty() && name[0] == '.') {
      if (it->is_directory()) it.disable_recursion_pending();
      continue;
    }
    if (it->is_regular_file() && name != "DICOMDIR") files.push_back(it->path().string());
  }
  if (ec) return Status::IoError(dir + ": cannot list: " + ec.message());
  std::sort(files.begin(), files.end());
  return files;
}

std::string describe(const SeriesScan& s, const gdcm::Scanner& scan) {
  const std::string& f = s.slices.front().file;
  std::string d = s.uid + " (" + std::to_string(s.slices.size()) + " slices, " + first(scan, f, kColumns) + "x" +
                  first(scan, f, kRows);
  if (!s.modality.empty()) d += ", " + s.modality;
  if (!s.description.empty()) d += ", '" + s.description + "'";
  return d + ")";
}

class DicomReader final : public VolumeReader {
 public:
  DicomReader(std::string name, VolumeInfo info, std::vector<std::string> slices, int bits_stored, bool is_signed)
      : name_(std::move(name)), info_(std::move(info)), slices_(std::move(slices)), bits_stored_(bits_stored),
        signed_(is_signed) {}
  const VolumeInfo& info() const override { return info_; }

  Status read_planes(int64_t z0, int64_t nz, void* out) override {
    RETURN_IF_ERROR(check_plane_range(name_, z0, nz, next_z_, info_.dims.z));
    const int64_t plane = info_.dims.x * info_.dims.y * static_cast<int64_t>(dtype_size(info_.dtype));
    // One slice at a time: GDCM is not known to be safe with readers on several threads
    // (SimpleITK has seen rare crashes reading DICOM concurrently), and a crash in an
    // import is worse than a slower one.
    for (int64_t k = 0; k < nz; ++k) RETURN_IF_ERROR(read_slice(z0 + k, static_cast<char*>(out) + k * plane, plane));
    next_z_ = z0 + nz;
    return Status::Ok();
  }

 private:
  Status read_slice(int64_t z, char* out, int64_t bytes) const {
    const std::string& file = slices_[z];
    gdcm::ImageReader r;
    r.SetFileName(file.c_str());
    if (!r.Read()) return Status::Corruption(file + ": not a DICOM image GDCM can read");
    const gdcm::Image& im = r.GetImage();
    if (static_cast<int64_t>(im.GetDimension(0)) != info_.dims.x || static_cast<int64_t>(im.GetDimension(1)) != info_.dims.y)
      return Status::Corruption(file + ": " + std::to_string(im.GetDimension(0)) + "x" +
                                std::to_string(im.GetDimension(1)) + " pixels, the series' other slices " +
                                std::to_string(info_.dims.x) + "x" + std::to_string(info_.dims.y));
    if (static_cast<int64_t>(im.GetBufferLength()) != bytes)
      return Status::Corruption(file + ": pixel data of " + std::to_string(im.GetBufferLength()) + " bytes, expected " +
                                std::to_string(bytes));
    if (!im.GetBuffer(out)) return Status::Corruption(file + ": the pixel data does not decode");
    fix_unused_bits(out, bytes);
    return Status::Ok();
  }

  // Bits above Bits Stored may hold anything (overlays, noise): masked off, or the sign
  // extended for signed pixels.
  void fix_unused_bits(char* out, int64_t bytes) const {
    const size_t size = dtype_size(info_.dtype);
    if (bits_stored_ >= static_cast<int>(8 * size)) return;
    if (size == 1) fix_bits(reinterpret_cast<uint8_t*>(out), bytes);
    else if (size == 2) fix_bits(reinterpret_cast<uint16_t*>(out), bytes / 2);
    else fix_bits(reinterpret_cast<uint32_t*>(out), bytes / 4);
  }
  template <typename U>
  void fix_bits(U* v, int64_t n) const {
    using S = std::make_signed_t<U>;
    const int shift = static_cast<int>(8 * sizeof(U)) - bits_stored_;
    const U mask = static_cast<U>((U{1} << bits_stored_) - 1);
    for (int64_t i = 0; i < n; ++i) {
      if (signed_) {
        v[i] = static_cast<U>(static_cast<S>(static_cast<U>(v[i] << shift)) >> shift);
      } else {
        v[i] = static_cast<U>(v[i] & mask);
      }
    }
  }

  std::string name_;
  VolumeInfo info_;
  std::vector<std::string> slices_;
  int bits_stored_;
  bool signed_;
  int64_t next_z_ = 0;
};

// Voxel (i, j, k) -> world RAS mm from Image Orientation / Position (Patient), as a NIfTI
// sform of code 1 (scanner): x along the row direction, y along the column direction, z
// along their normal (the slices in position order), from the first slice's position.
// DICOM's patient axes are LPS: x and y negated. REQUIRES: s's slices in order.
Orientation dicom_orientation(const SeriesScan& s, const Vec3& spacing) {
  const std::vector<double>& o = s.slices.front().orientation;
  const Vec row{o[0], o[1], o[2]}, col{o[3], o[4], o[5]};
  const Vec normal = cross(row, col);
  const Vec& p = s.slices.front().position;
  Orientation out;
  out.sform_code = 1;
  for (int r = 0; r < 3; ++r) {
    const double ras = r < 2 ? -1 : 1;
    out.sform[static_cast<size_t>(4 * r + 0)] = ras * row[r] * spacing.x;
    out.sform[static_cast<size_t>(4 * r + 1)] = ras * col[r] * spacing.y;
    out.sform[static_cast<size_t>(4 * r + 2)] = ras * normal[r] * spacing.z;
    out.sform[static_cast<size_t>(4 * r + 3)] = ras * p[r];
  }
  out.sform[15] = 1;
  for (double v : out.sform)
    if (!std::isfinite(v)) return Orientation();
  return out;
}

// The slices of one series in position order, with their spacing checked.
Status order_slices(const std::string& name, SeriesScan& s, Vec3* spacing, std::vector<std::string>* warnings) {
  const std::vector<double>& o = s.slices.front().orientation;
  const Vec row{o[0], o[1], o[2]}, col{o[3], o[4], o[5]};
  const Vec normal = cross(row, col);
  for (Slice& sl : s.slices) {
    for (int i = 0; i < 6; ++i) {
      if (std::abs(sl.orientation[i] - o[i]) > 1e-4)
        return Status::InvalidArgument(name + ": the orientation varies across the series (" + sl.file +
                                       " differs from " + s.slices.front().file + "); voltree reads one stack");
    }
    sl.along = dot(sl.position, normal);
  }
  std::sort(s.slices.begin(), s.slices.end(), [](const Slice& a, const Slice& b) { return a.along < b.along; });
  if (s.slices.size() < 2) return Status::Ok();
  const double extent = s.slices.back().along - s.slices.front().along;
  const double step = extent / static_cast<double>(s.slices.size() - 1);
  for (size_t i = 1; i < s.slices.size(); ++i) {
    const double gap = s.slices[i].along - s.slices[i - 1].along;
    if (gap < 1e-3) {
      return Status::InvalidArgument(name + ": two slices at the same position " +
                                     std::to_string(s.slices[i].along) + " mm (" + s.slices[i - 1].file + ", " +
                                     s.slices[i].file + "): several acquisitions in one series?");
    }
    if (std::abs(gap - step) > std::max(0.01, 0.05 * step)) {
      return Status::InvalidArgument(
          name + ": slices " + s.slices[i - 1].file + " and " + s.slices[i].file + " are " + std::to_string(gap) +
          " mm apart, the series' mean spacing is " + std::to_string(step) +
          " mm: a slice is missing or the spacing varies (voltree stores a regular grid)");
    }
  }
  spacing->z = step;
  // Gantry tilt: the positions do not move along the normal.
  const Vec d{s.slices.back().position[0] - s.slices.front().position[0],
              s.slices.back().position[1] - s.slices.front().position[1],
              s.slices.back().position[2] - s.slices.front().position[2]};
  const double len = std::sqrt(dot(d, d));
  if (len > 0 && std::abs(dot(d, normal)) / len < 0.9999) {
    warnings->push_back(name + ": the slices are sheared (gantry tilt of " +
                        std::to_string(std::acos(std::min(1.0, std::abs(dot(d, normal)) / len)) * 180 / M_PI) +
                        " degrees): placed as an unsheared stack");
  }
  return Status::Ok();
}

}  // namespace

Result<std::unique_ptr<VolumeReader>> open_dicom_gdcm(const std::string& path, const RawOptions& raw) {
  gdcm::Trace::SetWarning(false);
  gdcm::Trace::SetDebug(false);
  gdcm::Trace::SetError(false);
  std::error_code ec;
  const bool is_dir = fs::is_directory(path, ec);
  const std::string dir = is_dir ? path : fs::path(path).parent_path().string();
  ASSIGN_OR_RETURN(std::vector<std::string> listed, list_files(dir.empty() ? "." : dir));
  // GDCM sizes an element by its declared length before it reads it: only files whose
  // structure holds (storage/dicom_structure.h) reach it. A Part 10 file (DICM) that does
  // not is an error that names it; any other file is not DICOM (a README, a thumbnail).
  std::vector<std::string> files;
  for (std::string& f : listed) {
    Result<DicomStructure> checked = check_dicom_structure(f);
    if (checked.ok()) {
      files.push_back(std::move(f));
    } else if (looks_like_dicom(f)) {
      return checked.status();
    }
  }

  gdcm::Scanner scan;
  for (const gdcm::Tag& t : {kSeriesUid, kPosition, kOrientation, kRows, kColumns, kPixelSpacing, kSamples,
                             kBitsAllocated, kBitsStored, kPixelRepresentation, kSlope, kIntercept, kFrames,
                             kModality, kDescription, kPhotometric})
    scan.AddTag(t);
  if (!scan.Scan(files)) return Status::IoError(dir + ": cannot scan the DICOM files");

  std::map<std::string, SeriesScan> series;
  for (const std::string& f : files) {
    if (!scan.IsKey(f.c_str())) continue;  // not DICOM (a README, a thumbnail)
    const std::string uid = first(scan, f, kSeriesUid);
    if (uid.empty() || first(scan, f, kRows).empty()) continue;  // not an image (a report, a DICOMDIR)
    SeriesScan& s = series[uid];
    s.uid = uid;
    s.modality = first(scan, f, kModality);
    s.description = first(scan, f, kDescription);
    s.slices.push_back(Slice{f, {}, decimals(first(scan, f, kOrientation)), 0});
    const std::vector<double> p = decimals(first(scan, f, kPosition));
    if (p.size() != 3 || s.slices.back().orientation.size() != 6) {
      return Status::InvalidArgument(f + ": no usable Image Position / Orientation (Patient): cannot place the slice");
    }
    s.slices.back().position = {p[0], p[1], p[2]};
  }
  if (series.empty()) return Status::InvalidArgument(path + ": no DICOM image found");

  std::string want = raw.dicom_series;
  if (want.empty() && !is_dir && scan.IsKey(path.c_str())) want = first(scan, path, kSeriesUid);
  if (want.empty() && series.size() > 1) {
    std::string list;
    for (const auto& [uid, s] : series) list += (list.empty() ? "" : "; ") + describe(s, scan);
    return Status::InvalidArgument(path + " holds " + std::to_string(series.size()) +
                                   " series; choose one with --series UID: " + list);
  }
  if (want.empty()) want = series.begin()->first;
  auto it = series.find(want);
  if (it == series.end()) {
    std::string list;
    for (const auto& [uid, s] : series) list += (list.empty() ? "" : "; ") + describe(s, scan);
    return Status::NotFound(path + ": no series " + want + " (there are: " + list + ")");
  }
  SeriesScan& s = it->second;

  // Every slice must agree with the first on what makes one volume.
  const std::string& f0 = s.slices.front().file;
  for (const Slice& sl : s.slices) {
    for (const gdcm::Tag& t : {kRows, kColumns, kPixelSpacing, kSamples, kBitsAllocated, kBitsStored,
                               kPixelRepresentation, kSlope, kIntercept}) {
      if (first(scan, sl.file, t) != first(scan, f0, t)) {
        return Status::InvalidArgument(path + ": " + sl.file + " and " + f0 + " differ in tag " + t.PrintAsPipeSeparatedString() +
                                       " ('" + first(scan, sl.file, t) + "' vs '" + first(scan, f0, t) +
                                       "'): not one volume");
      }
    }
  }
  const std::string frames = first(scan, f0, kFrames);
  if (!frames.empty() && std::atoi(frames.c_str()) > 1)
    return Status::InvalidArgument(f0 + ": a multi-frame image (" + frames +
                                   " frames); voltree reads series of single-frame slices");
  const int samples = first(scan, f0, kSamples).empty() ? 1 : std::atoi(first(scan, f0, kSamples).c_str());
  if (samples != 1)
    return Status::InvalidArgument(f0 + ": " + std::to_string(samples) + " samples per pixel (colour); voltree reads grey images");
  const int bits = std::atoi(first(scan, f0, kBitsAllocated).c_str());
  const int stored = first(scan, f0, kBitsStored).empty() ? bits : std::atoi(first(scan, f0, kBitsStored).c_str());
  const bool is_signed = first(scan, f0, kPixelRepresentation) == "1";
  VolumeInfo info;
  if (bits == 8) info.dtype = is_signed ? DataType::kI8 : DataType::kU8;
  else if (bits == 16) info.dtype = is_signed ? DataType::kI16 : DataType::kU16;
  else if (bits == 32) info.dtype = is_signed ? DataType::kI32 : DataType::kU32;  // RT dose grids, say
  else
    return Status::InvalidArgument(f0 + ": " + std::to_string(bits) + "-bit " + (is_signed ? "signed" : "unsigned") +
                                   " pixels; voltree reads 8, 16 and 32-bit DICOM");
  if (stored < 1 || stored > bits)
    return Status::InvalidArgument(f0 + ": Bits Stored " + std::to_string(stored) + " of " + std::to_string(bits));

  info.dims = Dims3{std::atoll(first(scan, f0, kColumns).c_str()), std::atoll(first(scan, f0, kRows).c_str()),
                    static_cast<int64_t>(s.slices.size())};
  if (info.dims.x < 1 || info.dims.y < 1) return Status::InvalidArgument(f0 + ": no Rows / Columns");
  info.format = "dicom";
  // Pixel Spacing is (between rows, between columns): y first.
  const std::vector<double> ps = decimals(first(scan, f0, kPixelSpacing));
  if (ps.size() == 2 && ps[0] > 0 && ps[1] > 0) {
    info.spacing.x = ps[1];
    info.spacing.y = ps[0];
  } else {
    info.warnings.push_back(f0 + ": no Pixel Spacing: 1 mm used in x and y");
  }
  RETURN_IF_ERROR(order_slices(path, s, &info.spacing, &info.warnings));
  if (s.slices.size() == 1) info.warnings.push_back(path + ": a single slice: z spacing 1 mm");
  info.orientation = dicom_orientation(s, info.spacing);
  const std::vector<double> slope = decimals(first(scan, f0, kSlope)), inter = decimals(first(scan, f0, kIntercept));
  if (slope.size() == 1 && slope[0] != 0) info.scale_slope = slope[0];
  if (inter.size() == 1) info.scale_inter = inter[0];
  if (first(scan, f0, kPhotometric) == "MONOCHROME1")
    info.warnings.push_back(f0 + ": MONOCHROME1 (low values display bright); values stored as in the files");
  std::vector<std::string> ordered;
  for (const Slice& sl : s.slices) ordered.push_back(sl.file);
  info.files = ordered;
  RETURN_IF_ERROR(apply_header_overrides(path, raw, info));
  return std::unique_ptr<VolumeReader>(
      std::make_unique<DicomReader>(path, std::move(info), std::move(ordered), stored, is_signed));
}

}  // namespace voltree::reader

// The module's one entry point (storage/reader_dicom_loader.cc finds it with dlsym).
extern "C" __attribute__((visibility("default"))) void* voltree_dicom_open_function() {
  return reinterpret_cast<void*>(&voltree::reader::open_dicom_gdcm);
}
