// NIfTI-1 and NIfTI-2 single-file volumes (.nii, .nii.gz) through Debian's nifti_clib:
// nifti2_io parses either header (nifti_image_read(path, 0): header only; 64-bit dims and
// offsets), znzlib streams the voxels from vox_offset (gzip or plain). Types uint8,
// uint16, int16, float32.
//
// scl_slope / scl_inter are NOT applied: the reader hands out the stored values, so an
// import stays lossless and bit-identical to the file's voxels; they are passed on in
// VolumeInfo (the store records them, and transfer functions are in the scaled units).
// Slope 0 (or not finite) means no scaling, as the NIfTI standard says. Spacing comes from
// pixdim[1..3] (absolute values), converted to mm from xyz_units (metres, microns); a
// pixdim that is 0 or not finite becomes 1, a negative one its absolute value, each with
// a warning (VolumeInfo::warnings).
#define HAVE_ZLIB 1  // match the ABI of Debian's libznz (built with zlib)
#include <nifti2_io.h>
#include <znzlib.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <mutex>

#include "storage/reader_stream.h"

namespace voltree::reader {
namespace {

class ZnzSource final : public ByteSource {
 public:
  explicit ZnzSource(znzFile f) : f_(f) {}
  ~ZnzSource() override { znzclose(f_); }

  Status read(void* out, int64_t n) override {
    size_t got = znzread(out, 1, static_cast<size_t>(n), f_);
    if (got > static_cast<size_t>(n)) got = 0;  // znzread passes gzread's -1 on as a size_t
    pos_ += static_cast<int64_t>(got);
    if (static_cast<int64_t>(got) != n) {
      // znzlib does not pass zlib's error text on; its gzFile does (a checksum mismatch is
      // not a truncation).
      if (gzipped()) {
        int err = Z_OK;
        gzerror(f_->zfptr, &err);
        if (err != Z_OK && err != Z_STREAM_END) return gzip_status(f_->zfptr, pos_);
      }
      return Status::Corruption("truncated: image data ends at byte " + std::to_string(pos_) +
                                " of the (decoded) file, " + std::to_string(n - static_cast<int64_t>(got)) +
                                " bytes short");
    }
    return Status::Ok();
  }

  Status finish() override { return gzipped() ? gzip_finish(f_->zfptr, pos_) : Status::Ok(); }

  Status skip(int64_t n) override {
    if (znzseek(f_, static_cast<znz_off_t>(pos_ + n), SEEK_SET) < 0) {
      return Status::Corruption("cannot skip to byte " + std::to_string(pos_ + n) + " of the image data");
    }
    pos_ += n;
    return Status::Ok();
  }

  Status seek_to(int64_t offset) {
    pos_ = 0;
    return skip(offset);
  }

 private:
  bool gzipped() const { return f_->withz && f_->zfptr != nullptr; }
  znzFile f_;
  int64_t pos_ = 0;
};

Result<std::unique_ptr<ZnzSource>> open_znz(const std::string& path) {
  znzFile f = znzopen(path.c_str(), "rb", nifti_is_gzfile(path.c_str()));
  if (znz_isnull(f)) return Status::IoError(path + ": cannot open: " + std::strerror(errno));
  return std::make_unique<ZnzSource>(f);
}

// dim[0], the number of dimensions: 1 to 7 (the header has room for 7).
Status check_ndim(const std::string& path, int64_t ndim) {
  if (ndim >= 1 && ndim <= 7) return Status::Ok();
  return Status::Corruption(path + ": NIfTI header: dim[0] (the number of dimensions) is " + std::to_string(ndim) +
                            ", not 1 to 7");
}

// niftiio reports failures only on stderr, with no reason code. Checking the fixed part of
// the header first gives the user one line saying what is wrong.
// pixdim[1..3] as the file holds them: niftiio replaces 0 and non-finite ones by 1 without
// a word, and the import must say so.
Status precheck_header(const std::string& path, double raw_pixdim[3]) {
  ASSIGN_OR_RETURN(auto src, open_znz(path));
  unsigned char h[540];
  if (Status rs = src->read(h, 348); !rs.ok()) {
    // A small .nii.gz is decoded whole at the first read, so a damaged one (its checksum)
    // fails here: that is said as it is, not as a short file.
    if (rs.message().rfind("truncated", 0) != 0) return rs.WithContext(path);
    return Status::Corruption(path + ": file ends inside the 348-byte NIfTI-1 header");
  }
  int32_t sizeof_hdr;
  std::memcpy(&sizeof_hdr, h, 4);
  const bool swapped2 = __builtin_bswap32(static_cast<uint32_t>(sizeof_hdr)) == 540;
  if (sizeof_hdr == 540 || swapped2) {
    // NIfTI-2: 64-bit dims and offsets, double pixdim (at byte 104), magic "n+2" at byte 4.
    if (Status rs = src->read(h + 348, 540 - 348); !rs.ok()) {
      if (rs.message().rfind("truncated", 0) != 0) return rs.WithContext(path);
      return Status::Corruption(path + ": file ends inside the 540-byte NIfTI-2 header");
    }
    if (std::memcmp(h + 4, "n+2", 4) != 0) {
      if (std::memcmp(h + 4, "ni2", 4) == 0)
        return Status::Unsupported(path + ": two-file NIfTI (.hdr/.img) is not supported; use .nii");
      return Status::Corruption(path + ": a 540-byte header without the NIfTI-2 magic 'n+2'");
    }
    // dim[0] (int64 at byte 16) before niftiio sees it: its NIfTI-2 conversion loops over
    // dim[2..dim[0]] without bounding dim[0], out of its stack (a 613-byte file: SIGSEGV).
    uint64_t ndim;
    std::memcpy(&ndim, h + 16, 8);
    if (swapped2) ndim = __builtin_bswap64(ndim);
    RETURN_IF_ERROR(check_ndim(path, static_cast<int64_t>(ndim)));
    for (int a = 0; a < 3; ++a) {
      uint64_t bits;
      std::memcpy(&bits, h + 104 + 8 * (a + 1), 8);
      if (swapped2) bits = __builtin_bswap64(bits);
      std::memcpy(&raw_pixdim[a], &bits, 8);
    }
    uint64_t off;
    std::memcpy(&off, h + 168, 8);
    if (swapped2) off = __builtin_bswap64(off);
    if (static_cast<int64_t>(off) < 540)  // niftiio would read from byte 540
      return Status::Corruption(path + ": vox_offset " + std::to_string(static_cast<int64_t>(off)) +
                                " lies inside the 540-byte NIfTI-2 header");
    return Status::Ok();
  }
  if (sizeof_hdr != 348 && __builtin_bswap32(static_cast<uint32_t>(sizeof_hdr)) != 348) {
    return Status::Corruption(path + ": not a NIfTI file (sizeof_hdr is " + std::to_string(sizeof_hdr) +
                              ", not 348 or 540)");
  }
  if (std::memcmp(h + 344, "n+1", 4) != 0) {
    if (std::memcmp(h + 344, "ni1", 4) == 0) {
      return Status::Unsupported(path + ": two-file NIfTI (.hdr/.img) is not supported; use .nii");
    }
    return Status::Unsupported(path + ": no NIfTI-1 magic 'n+1' (an Analyze 7.5 header?)");
  }
  const bool swapped = sizeof_hdr != 348;
  uint16_t ndim;
  std::memcpy(&ndim, h + 40, 2);
  if (swapped) ndim = __builtin_bswap16(ndim);
  RETURN_IF_ERROR(check_ndim(path, static_cast<int16_t>(ndim)));
  for (int a = 0; a < 3; ++a) {
    uint32_t bits;
    std::memcpy(&bits, h + 76 + 4 * (a + 1), 4);
    if (swapped) bits = __builtin_bswap32(bits);
    float f;
    std::memcpy(&f, &bits, 4);
    raw_pixdim[a] = f;
  }
  // vox_offset (float at byte 108): niftiio reads a negative or NaN one as 348, so the
  // voxels would come from inside the header's extension bytes, shifted, without a word.
  uint32_t obits;
  std::memcpy(&obits, h + 108, 4);
  if (swapped) obits = __builtin_bswap32(obits);
  float off;
  std::memcpy(&off, &obits, 4);
  if (!std::isfinite(off) || off < 348) {
    char m[64];
    std::snprintf(m, sizeof m, "%g", static_cast<double>(off));
    return Status::Corruption(path + ": vox_offset " + m + " is not an offset past the 348-byte NIfTI-1 header");
  }
  return Status::Ok();
}

Result<DataType> map_datatype(const std::string& path, int dt) {
  switch (dt) {
    case DT_UINT8: return DataType::kU8;
    case DT_UINT16: return DataType::kU16;
    case DT_INT16: return DataType::kI16;
    case DT_FLOAT32: return DataType::kF32;
    case DT_INT8: return DataType::kI8;
    case DT_UINT32: return DataType::kU32;
    case DT_INT32: return DataType::kI32;
    case DT_FLOAT64: return DataType::kF64;
    default:
      return Status::Unsupported(path + ": NIfTI datatype " + nifti_datatype_string(dt) + " (" +
                                 std::to_string(dt) + ") is not supported (int8, uint8, int16, uint16, "
                                 "int32, uint32, float32, float64)");
  }
}

double units_to_mm(int units) {
  switch (units) {
    case NIFTI_UNITS_METER: return 1000.0;
    case NIFTI_UNITS_MICRON: return 0.001;
    default: return 1.0;  // mm or unknown: NIfTI tools assume mm
  }
}

// niftiio keeps its options in globals; it is not thread-safe. Header reads are short,
// so they are serialised.
std::mutex& nifti_mutex() {
  static std::mutex m;
  return m;
}

// The qform and sform as given (codes > 0 only; a matrix with a non-finite entry is dropped,
// the JSON meta could not hold it).
Orientation orientation_of(const nifti_image* nim) {
  Orientation o;
  auto take = [](const auto& m, std::array<double, 16>* out) {
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) {
        (*out)[static_cast<size_t>(4 * r + c)] = static_cast<double>(m[r][c]);
        if (!std::isfinite((*out)[static_cast<size_t>(4 * r + c)])) return false;
      }
    return true;
  };
  if (nim->qform_code > 0 && take(nim->qto_xyz.m, &o.qform)) o.qform_code = nim->qform_code;
  if (nim->sform_code > 0 && take(nim->sto_xyz.m, &o.sform)) o.sform_code = nim->sform_code;
  if (o.qform_code == 0) o.qform = {};
  if (o.sform_code == 0) o.sform = {};
  return o;
}

}  // namespace

Result<std::unique_ptr<VolumeReader>> open_nifti(const std::string& path, const RawOptions& raw) {
  double raw_pixdim[3];
  RETURN_IF_ERROR(precheck_header(path, raw_pixdim));
  VolumeInfo info;
  info.format = "nifti";
  int64_t offset = 0, steps = 1;
  bool big_endian = false;
  std::string data_file;
  {
    std::lock_guard<std::mutex> lock(nifti_mutex());
    nifti_set_debug_level(0);
    nifti_image* nim = nifti_image_read(path.c_str(), 0);
    if (nim == nullptr) return Status::Corruption(path + ": nifti2_io could not parse the NIfTI header");
    struct Free {
      nifti_image* p;
      ~Free() { nifti_image_free(p); }
    } free_nim{nim};
    int64_t extra = 1;
    for (int d = 5; d <= 7; ++d) extra *= std::max<int64_t>(1, nim->dim[d]);
    if (nim->dim[0] > 4 && extra > 1) {
      return Status::Unsupported(path + ": a " + std::to_string(nim->dim[0]) +
                                 "-D NIfTI image (dim[5..] = " + std::to_string(extra) +
                                 " volumes per time step) is not supported; only 3-D and 4-D (time)");
    }
    steps = nim->dim[0] >= 4 ? std::max<int64_t>(1, nim->dim[4]) : 1;
    if (steps > 1 && (raw.time_step < 0 || raw.time_step >= steps)) {
      return Status::InvalidArgument(path + ": a 4-D NIfTI of " + std::to_string(steps) +
                                     " time steps: `voltree import` makes a time series of it" +
                                     (raw.time_step >= 0 ? " (step " + std::to_string(raw.time_step) + " out of range)" : ""));
    }
    ASSIGN_OR_RETURN(info.dtype, map_datatype(path, nim->datatype));
    info.dims = Dims3{nim->nx, nim->ny, nim->dim[0] >= 3 ? nim->nz : 1};
    const double mm = units_to_mm(nim->xyz_units);
    const double px[3] = {nim->dx, nim->dy, nim->dz};
    for (int a = 0; a < 3; ++a) {
      double v = std::fabs(static_cast<double>(px[a])) * mm;
      info.spacing[a] = (v > 0 && std::isfinite(v)) ? v : 1.0;
      // The file's own value (niftiio has already replaced 0 and NaN by 1).
      const double f = raw_pixdim[a];
      if (!(f > 0 && std::isfinite(f))) {
        char w[200];
        if (f < 0 && std::isfinite(f))
          std::snprintf(w, sizeof w, "%s: pixdim[%d] is %g: its absolute value used as the spacing", path.c_str(),
                        a + 1, f);
        else
          std::snprintf(w, sizeof w, "%s: pixdim[%d] is %g, not a spacing: 1 used", path.c_str(), a + 1, f);
        info.warnings.push_back(w);
      }
    }
    const double slope = nim->scl_slope, inter = nim->scl_inter;
    if (slope != 0 && std::isfinite(slope)) {
      info.scale_slope = slope;
      info.scale_inter = std::isfinite(inter) ? inter : 0.0;
    }
    offset = nim->iname_offset;
    // byteorder is MSB_FIRST or LSB_FIRST (private to nifti2_io.c); the host is little-endian.
    big_endian = nim->byteorder != nifti_short_order();
    data_file = nim->iname ? nim->iname : path;
    info.orientation = orientation_of(nim);
  }
  ASSIGN_OR_RETURN(int64_t need, volume_bytes(path, info.dims, info.dtype));
  if (raw.spacing) info.warnings.clear();  // the spacing given replaces pixdim's
  RETURN_IF_ERROR(apply_header_overrides(path, raw, info));
  info.files = {path};
  if (data_file != path) info.files.push_back(data_file);
  if (offset < 348) {  // (NIfTI-2: nifti2_io refuses an offset inside its 540 bytes)
    return Status::Corruption(path + ": vox_offset " + std::to_string(offset) + " lies inside the header");
  }
  if (!nifti_is_gzfile(data_file.c_str())) {
    ASSIGN_OR_RETURN(int64_t size, file_size(data_file));
    if (size < offset + steps * need) {
      return Status::Corruption(path + ": truncated: file is " + std::to_string(size) +
                                " bytes, but the header's " + (steps > 1 ? std::to_string(steps) + " x " : std::string()) +
                                info.dims.ToString() + " " +
                                dtype_name(info.dtype) + " from vox_offset " + std::to_string(offset) +
                                " needs " + std::to_string(offset + steps * need));
    }
  }
  ASSIGN_OR_RETURN(auto src, open_znz(data_file));
  // A time step of a 4-D file: its volume follows the earlier ones.
  if (steps > 1) offset += static_cast<int64_t>(raw.time_step) * need;
  RETURN_IF_ERROR(src->seek_to(offset).WithContext(path));
  return make_stream_reader(path, info, big_endian, std::move(src));
}

Result<int64_t> nifti_time_steps(const std::string& path) {
  double raw_pixdim[3];
  RETURN_IF_ERROR(precheck_header(path, raw_pixdim));
  std::lock_guard<std::mutex> lock(nifti_mutex());
  nifti_set_debug_level(0);
  nifti_image* nim = nifti_image_read(path.c_str(), 0);
  if (nim == nullptr) return Status::Corruption(path + ": nifti2_io could not parse the NIfTI header");
  const int64_t steps = nim->dim[0] >= 4 ? std::max<int64_t>(1, nim->dim[4]) : 1;
  nifti_image_free(nim);
  return steps;
}

}  // namespace voltree::reader
