// open_volume and what every format shares: byte sources (plain file, gzip), the plane
// streamer with byte swapping, and the size arithmetic. The formats live in
// reader_raw.cc, reader_nrrd.cc and reader_nifti.cc.
#include "storage/volume_reader.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <atomic>
#include <cstdio>
#include <cstring>
#include <thread>
#include <filesystem>
#include <limits>

#include "storage/reader_stream.h"

namespace voltree {
namespace reader {

static_assert(kHostLittleEndian, "voltree assumes a little-endian host (store format)");

namespace {

std::string errno_text(int e) { return std::strerror(e); }

// Reads from an fd with pread, so skipping is free and EINTR is retried.
class FileSource final : public ByteSource {
 public:
  FileSource(int fd, int64_t offset) : fd_(fd), pos_(offset) {}
  ~FileSource() override { ::close(fd_); }

  Status read(void* out, int64_t n) override {
    auto* p = static_cast<char*>(out);
    int64_t done = 0;
    while (done < n) {
      // Linux caps one read at ~2 GiB; ask for at most 1 GiB at a time.
      size_t ask = static_cast<size_t>(std::min<int64_t>(n - done, int64_t{1} << 30));
      ssize_t r = ::pread(fd_, p + done, ask, pos_);
      if (r < 0) {
        if (errno == EINTR) continue;
        return Status::IoError("read at byte " + std::to_string(pos_) + ": " + errno_text(errno));
      }
      if (r == 0) {
        return Status::Corruption("truncated: data ends at byte " + std::to_string(pos_) + " of the file, " +
                                  std::to_string(n - done) + " bytes short");
      }
      done += r;
      pos_ += r;
    }
    return Status::Ok();
  }

  Status skip(int64_t n) override {
    pos_ += n;
    return Status::Ok();
  }

 private:
  int fd_;
  int64_t pos_;
};

// zlib's gz* stream over an fd positioned at the start of the gzip data. Tracks how many
// decoded bytes it handed out so a truncated stream says where it ended.
class GzipSource final : public ByteSource {
 public:
  explicit GzipSource(gzFile gz) : gz_(gz) {}
  ~GzipSource() override { gzclose(gz_); }

  Status read(void* out, int64_t n) override {
    auto* p = static_cast<char*>(out);
    int64_t done = 0;
    while (done < n) {
      unsigned ask = static_cast<unsigned>(std::min<int64_t>(n - done, int64_t{1} << 30));
      int r = gzread(gz_, p + done, ask);
      if (r < 0) return gzip_status(gz_, decoded_);
      done += r;
      decoded_ += r;
      if (static_cast<unsigned>(r) < ask) {
        int err = Z_OK;
        gzerror(gz_, &err);
        if (err != Z_OK && err != Z_STREAM_END) return gzip_status(gz_, decoded_);
        return Status::Corruption("truncated: gzip data ends after " + std::to_string(decoded_) +
                                  " decoded bytes, " + std::to_string(n - done) + " bytes short");
      }
    }
    return Status::Ok();
  }

  Status skip(int64_t n) override {
    char buf[1 << 16];
    while (n > 0) {
      int64_t k = std::min<int64_t>(n, sizeof buf);
      RETURN_IF_ERROR(read(buf, k));
      n -= k;
    }
    return Status::Ok();
  }

  Status finish() override { return gzip_finish(gz_, decoded_); }

 private:
  gzFile gz_;
  int64_t decoded_ = 0;
};

Result<int> open_fd(const std::string& path) {
  int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    int e = errno;
    if (e == ENOENT) return Status::NotFound(path + ": no such file");
    return Status::IoError(path + ": cannot open: " + errno_text(e));
  }
  return fd;
}

class StreamVolumeReader final : public VolumeReader {
 public:
  StreamVolumeReader(std::string name, VolumeInfo info, bool data_big_endian,
                     std::unique_ptr<ByteSource> source)
      : name_(std::move(name)),
        info_(std::move(info)),
        swap_(data_big_endian == kHostLittleEndian && dtype_size(info_.dtype) > 1),
        plane_bytes_(info_.dims.x * info_.dims.y * static_cast<int64_t>(dtype_size(info_.dtype))),
        source_(std::move(source)) {}

  const VolumeInfo& info() const override { return info_; }

  Status read_planes(int64_t z0, int64_t nz, void* out) override {
    if (!failed_.ok()) return failed_;
    RETURN_IF_ERROR(check_plane_range(name_, z0, nz, next_z_, info_.dims.z));
    Status s = Status::Ok();
    if (z0 > next_z_) s = source_->skip((z0 - next_z_) * plane_bytes_);
    if (s.ok() && nz > 0) s = source_->read(out, nz * plane_bytes_);
    if (!s.ok()) {
      // The stream position is unknown after a failure: every later read fails the same.
      failed_ = s.WithContext(name_ + ": reading planes " +
                              std::to_string(z0) + ".." + std::to_string(z0 + nz - 1) + " of " +
                              std::to_string(info_.dims.z) + " (" + info_.dims.ToString() + " " +
                              dtype_name(info_.dtype) + ")");
      return failed_;
    }
    if (s.ok() && nz > 0 && z0 + nz == info_.dims.z) {
      s = source_->finish();  // the gzip trailer's checksum, now that all data is in
      if (!s.ok()) {
        failed_ = s.WithContext(name_);
        return failed_;
      }
    }
    if (swap_) byte_swap(out, nz * info_.dims.x * info_.dims.y, dtype_size(info_.dtype));
    next_z_ = z0 + nz;
    return Status::Ok();
  }

 private:
  std::string name_;
  VolumeInfo info_;
  bool swap_;
  int64_t plane_bytes_;
  std::unique_ptr<ByteSource> source_;
  int64_t next_z_ = 0;
  Status failed_;
};

}  // namespace

Status decode_in_parallel(int64_t n, int want, const std::function<Status(int64_t)>& decode) {
  const int64_t cores = want > 0 ? want : std::min<int64_t>(std::max(1u, std::thread::hardware_concurrency()), 8);
  const int64_t threads = std::min<int64_t>(n, cores);
  if (threads <= 1) {
    for (int64_t k = 0; k < n; ++k) RETURN_IF_ERROR(decode(k));
    return Status::Ok();
  }
  std::vector<Status> results(static_cast<size_t>(n));
  std::atomic<int64_t> next{0};
  auto work = [&] {
    for (int64_t k; (k = next.fetch_add(1)) < n;) results[static_cast<size_t>(k)] = decode(k);
  };
  std::vector<std::thread> pool;
  for (int64_t t = 1; t < threads; ++t) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
  for (const Status& s : results) RETURN_IF_ERROR(s);
  return Status::Ok();
}

bool natural_less(const std::string& a, const std::string& b) {
  size_t i = 0, j = 0;
  while (i < a.size() && j < b.size()) {
    if (std::isdigit(static_cast<unsigned char>(a[i])) && std::isdigit(static_cast<unsigned char>(b[j]))) {
      size_t i1 = i, j1 = j;
      while (i1 < a.size() && std::isdigit(static_cast<unsigned char>(a[i1]))) ++i1;
      while (j1 < b.size() && std::isdigit(static_cast<unsigned char>(b[j1]))) ++j1;
      std::string na = a.substr(i, i1 - i), nb = b.substr(j, j1 - j);
      na.erase(0, std::min(na.find_first_not_of('0'), na.size()));
      nb.erase(0, std::min(nb.find_first_not_of('0'), nb.size()));
      if (na.size() != nb.size()) return na.size() < nb.size();
      if (na != nb) return na < nb;
      i = i1, j = j1;
    } else {
      if (a[i] != b[j]) return a[i] < b[j];
      ++i, ++j;
    }
  }
  return a.size() - i < b.size() - j;
}

Status check_plane_range(const std::string& name, int64_t z0, int64_t nz, int64_t next_z, int64_t depth) {
  if (nz >= 0 && z0 >= next_z && z0 + nz <= depth) return Status::Ok();
  return Status::InvalidArgument(name + ": read_planes(" + std::to_string(z0) + ", " + std::to_string(nz) +
                                 ") out of order or past z = " + std::to_string(depth) + " (next plane is " +
                                 std::to_string(next_z) + ")");
}

std::vector<std::string> folder_volume_files(const std::string& dir) {
  std::vector<std::string> files;
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
    const std::string name = e.path().filename().string(), l = lower(name);
    if (!e.is_regular_file(ec) || name[0] == '.') continue;
    if (ends_with(l, ".nii") || ends_with(l, ".nii.gz") || ends_with(l, ".nrrd") || ends_with(l, ".nhdr"))
      files.push_back(e.path().string());
  }
  std::sort(files.begin(), files.end(), natural_less);
  return files;
}

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

Status gzip_status(gzFile gz, int64_t decoded) {
  int err = Z_OK;
  const char* msg = gzerror(gz, &err);
  if (err == Z_ERRNO) {
    return Status::IoError("reading gzip data: " + errno_text(errno));
  }
  if (err == Z_BUF_ERROR) {  // zlib's "unexpected end of file"
    return Status::Corruption("truncated: gzip data ends after " + std::to_string(decoded) +
                              " decoded bytes (the file is cut short)");
  }
  // gzerror prefixes the stream's name ("<fd:3>: "), which means nothing to a user.
  std::string text = msg ? msg : "zlib error";
  if (size_t colon = text.find(">: "); text.rfind("<fd:", 0) == 0 && colon != std::string::npos) {
    text = text.substr(colon + 3);
  }
  // The trailer's checks (inflate's own words): the data decoded completely but differs
  // from what was compressed. Not a truncation.
  if (text.find("incorrect data check") != std::string::npos)
    return Status::Corruption("gzip checksum error: the CRC-32 of the decoded data does not match the "
                              "file's (the data is damaged), after " + std::to_string(decoded) + " decoded bytes");
  if (text.find("incorrect length check") != std::string::npos)
    return Status::Corruption("gzip checksum error: the decoded length does not match the file's trailer, after " +
                              std::to_string(decoded) + " decoded bytes");
  return Status::Corruption("gzip data is damaged after " + std::to_string(decoded) +
                            " decoded bytes: " + text);
}

Status gzip_finish(gzFile gz, int64_t decoded) {
  char extra;
  const int r = gzread(gz, &extra, 1);
  if (r < 0) return gzip_status(gz, decoded);
  if (r == 0) {
    int err = Z_OK;
    gzerror(gz, &err);
    // A clean end; a missing trailer (Z_BUF_ERROR) after all the data is left alone, as
    // before: the voxels are all there, and nothing could check them.
    if (err != Z_OK && err != Z_STREAM_END && err != Z_BUF_ERROR) return gzip_status(gz, decoded);
  }
  return Status::Ok();  // more data than the header needs: ignored, as before
}

Result<std::unique_ptr<ByteSource>> open_file_source(const std::string& path, int64_t offset) {
  ASSIGN_OR_RETURN(int fd, open_fd(path));
  ::posix_fadvise(fd, 0, 0, POSIX_FADV_SEQUENTIAL);
  return std::unique_ptr<ByteSource>(new FileSource(fd, offset));
}

Result<std::unique_ptr<ByteSource>> open_gzip_source(const std::string& path, int64_t offset) {
  ASSIGN_OR_RETURN(int fd, open_fd(path));
  if (::lseek(fd, offset, SEEK_SET) != offset) {
    int e = errno;
    ::close(fd);
    return Status::IoError(path + ": cannot seek to byte " + std::to_string(offset) + ": " +
                           errno_text(e));
  }
  gzFile gz = gzdopen(fd, "rb");  // owns fd from here on
  if (gz == nullptr) {
    ::close(fd);
    return Status::ResourceExhausted(path + ": zlib could not allocate a gzip stream");
  }
  gzbuffer(gz, 1 << 18);
  // zlib reads non-gzip data "transparently" as is; a header that promises gzip must
  // not silently hand out the raw bytes.
  if (gzdirect(gz) == 1) {
    gzclose(gz);
    return Status::Corruption(path + ": data at byte " + std::to_string(offset) +
                              " should be gzip-compressed but is not");
  }
  return std::unique_ptr<ByteSource>(new GzipSource(gz));
}

Result<int64_t> file_size(const std::string& path) {
  struct stat st;
  if (::stat(path.c_str(), &st) != 0) {
    int e = errno;
    if (e == ENOENT) return Status::NotFound(path + ": no such file");
    return Status::IoError(path + ": " + errno_text(e));
  }
  if (S_ISDIR(st.st_mode)) return Status::InvalidArgument(path + ": is a directory, not a volume file");
  return static_cast<int64_t>(st.st_size);
}

Result<int64_t> volume_bytes(const std::string& what, const Dims3& dims, DataType dtype) {
  if (dims.x < 1 || dims.y < 1 || dims.z < 1) {
    return Status::InvalidArgument(what + ": dims " + dims.ToString() + " must all be >= 1");
  }
  const int64_t kMax = int64_t{1} << 62;
  int64_t bytes = static_cast<int64_t>(dtype_size(dtype));
  for (int a = 0; a < 3; ++a) {
    if (dims[a] > kMax / bytes) {
      return Status::InvalidArgument(what + ": dims " + dims.ToString() + " are too large");
    }
    bytes *= dims[a];
  }
  return bytes;
}

void byte_swap(void* data, int64_t n, size_t size) {
  auto* p = static_cast<uint8_t*>(data);
  if (size == 2) {
    for (int64_t i = 0; i < n; ++i) {
      uint16_t v;
      std::memcpy(&v, p + 2 * i, 2);
      v = __builtin_bswap16(v);
      std::memcpy(p + 2 * i, &v, 2);
    }
  } else if (size == 4) {
    for (int64_t i = 0; i < n; ++i) {
      uint32_t v;
      std::memcpy(&v, p + 4 * i, 4);
      v = __builtin_bswap32(v);
      std::memcpy(p + 4 * i, &v, 4);
    }
  } else if (size > 1) {
    for (int64_t i = 0; i < n; ++i) std::reverse(p + i * size, p + (i + 1) * size);
  }
}

std::unique_ptr<VolumeReader> make_stream_reader(std::string name, VolumeInfo info,
                                                 bool data_big_endian,
                                                 std::unique_ptr<ByteSource> source) {
  return std::make_unique<StreamVolumeReader>(std::move(name), std::move(info), data_big_endian,
                                              std::move(source));
}

Status apply_header_overrides(const std::string& path, const RawOptions& raw, VolumeInfo& info) {
  // Options of other formats are refused, not ignored (--header-bytes 100 on a NIfTI was).
  const std::string format = info.format == "nifti" ? "NIfTI" : info.format == "nrrd" ? "NRRD"
                             : info.format == "tiff" ? "TIFF" : info.format == "dicom" ? "DICOM" : info.format;
  if (raw.header_bytes != 0 || raw.big_endian)
    return Status::InvalidArgument(path + ": --header-bytes and --big-endian are for raw files; this " + format +
                                   " file says where its voxels start and their byte order");
  if (!raw.dicom_series.empty() && info.format != "dicom")
    return Status::InvalidArgument(path + ": --series picks a series of a DICOM folder; this is a " + format + " volume");
  if (raw.dims && !(*raw.dims == info.dims)) {
    return Status::InvalidArgument(path + ": --dims " + raw.dims->ToString() +
                                   " disagree with the header's " + info.dims.ToString());
  }
  if (raw.dtype && *raw.dtype != info.dtype) {
    return Status::InvalidArgument(path + ": --type " + dtype_name(*raw.dtype) +
                                   " disagrees with the header's " + dtype_name(info.dtype));
  }
  if (raw.spacing) {
    info.spacing = *raw.spacing;
    // A header's qform and sform carry its own voxel size in their columns: rescale them to
    // the spacing given, so that the store's placement and its spacing agree (the rotation
    // and voxel 0's world position stay as the file gives them).
    bool rescaled = false;
    for (std::array<double, 16>* m : {&info.orientation.qform, &info.orientation.sform}) {
      const int code = m == &info.orientation.qform ? info.orientation.qform_code : info.orientation.sform_code;
      if (code <= 0) continue;
      for (int c = 0; c < 3; ++c) {
        double norm = 0;
        for (int r = 0; r < 3; ++r) norm += (*m)[4 * r + c] * (*m)[4 * r + c];
        norm = std::sqrt(norm);
        if (!(norm > 0) || !std::isfinite(norm)) continue;
        const double k = info.spacing[c] / norm;
        if (std::fabs(k - 1) > 1e-6) rescaled = true;
        for (int r = 0; r < 3; ++r) (*m)[4 * r + c] *= k;
      }
    }
    if (rescaled) {
      char w[160];
      std::snprintf(w, sizeof w, "--spacing %gx%gx%g replaces the voxel size of", info.spacing.x, info.spacing.y,
                    info.spacing.z);
      info.warnings.push_back(path + ": " + w +
                              " the header's orientation: its axes are rescaled to it (voxel 0 keeps its "
                              "world position)");
    }
  }
  for (int a = 0; a < 3; ++a) {
    if (!(info.spacing[a] > 0) || !std::isfinite(info.spacing[a])) {
      return Status::InvalidArgument(path + ": spacing " + std::to_string(info.spacing[a]) +
                                     " on axis " + std::to_string(a) + " must be positive");
    }
  }
  return Status::Ok();
}

}  // namespace reader

Result<std::unique_ptr<VolumeReader>> open_volume(const std::string& path, const RawOptions& raw) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) {
    const std::vector<std::string> steps = reader::folder_volume_files(path);
    if (reader::folder_holds_tiff(path)) {
      // Which one is meant cannot be told: the TIFFs were taken and the others left unsaid.
      if (!steps.empty())
        return Status::InvalidArgument(path + " holds TIFF images and " + std::to_string(steps.size()) +
                                       " NIfTI/NRRD volumes (" + steps.front() +
                                       "): give one file, or a folder of one kind");
      return reader::open_tiff(path, raw);
    }
    if (steps.empty()) {
      if (std::filesystem::exists(std::filesystem::path(path) / "data.mdb", ec))
        return Status::InvalidArgument(path + " is a voltree store, not a volume to import (voltree export gives its voxels)");
      if (std::filesystem::is_empty(path, ec))
        return Status::InvalidArgument(path + " is an empty folder: no TIFF, NIfTI, NRRD or DICOM volume to import");
      return reader::open_dicom(path, raw);
    }
    // One volume in a folder is that volume, not a series of one.
    if (steps.size() == 1 && raw.time_step < 0) return open_volume(steps[0], raw);
    if (raw.time_step < 0 || raw.time_step >= static_cast<int64_t>(steps.size())) {
      return Status::InvalidArgument(path + ": a folder of " + std::to_string(steps.size()) +
                                     " volumes, the steps of a time series: `voltree import` makes a series of it");
    }
    RawOptions one = raw;
    one.time_step = -1;
    return open_volume(steps[static_cast<size_t>(raw.time_step)], one);
  }
  // Existence first, so a missing file is NotFound whatever its extension.
  RETURN_IF_ERROR(reader::file_size(path).status());
  std::string l = reader::lower(path);
  using reader::ends_with;
  if (ends_with(l, ".dcm") || ends_with(l, ".dicom") || reader::looks_like_dicom(path)) {
    return reader::open_dicom(path, raw);
  }
  if (ends_with(l, ".raw") || ends_with(l, ".bin") || ends_with(l, ".dat")) {
    return reader::open_raw(path, raw);
  }
  if (ends_with(l, ".nrrd") || ends_with(l, ".nhdr")) return reader::open_nrrd(path, raw);
  if (ends_with(l, ".tif") || ends_with(l, ".tiff")) return reader::open_tiff(path, raw);
  if (ends_with(l, ".nii") || ends_with(l, ".nii.gz")) return reader::open_nifti(path, raw);
  return Status::InvalidArgument(
      path + ": unknown volume format; expected .raw/.bin/.dat (with --dims and --type), "
             ".nrrd, .nhdr, .nii, .nii.gz, .tif/.tiff, a DICOM file, or a folder of a DICOM series or of TIFFs");
}

Result<int64_t> count_time_steps(const std::string& path) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) {
    if (reader::folder_holds_tiff(path)) return int64_t{1};
    const size_t n = reader::folder_volume_files(path).size();
    return static_cast<int64_t>(std::max<size_t>(n, 1));
  }
  const std::string l = reader::lower(path);
  if (reader::ends_with(l, ".nii") || reader::ends_with(l, ".nii.gz")) return reader::nifti_time_steps(path);
  if (reader::ends_with(l, ".nrrd") || reader::ends_with(l, ".nhdr")) return reader::nrrd_time_steps(path);
  return int64_t{1};
}

}  // namespace voltree
