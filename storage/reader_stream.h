// Internal to the volume readers (volume_reader.cc, reader_*.cc); not a public header.
//
// Every format reduces to the same thing: a byte stream (a plain file from an offset, a
// gzip stream, a znz stream) holding dims.count() values of one type, x fastest, in a
// known byte order. StreamVolumeReader turns such a stream into planes; the per-format
// files only parse headers and pick the stream.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <zlib.h>

#include "storage/status.h"
#include "storage/types.h"
#include "storage/volume_reader.h"

namespace voltree::reader {

// A forward-only byte stream. Not thread-safe.
class ByteSource {
 public:
  virtual ~ByteSource() = default;
  // Reads exactly n bytes into out. A stream that ends early is Corruption ("data ends
  // after B of the N bytes it needs"); an OS or decoder failure is IoError/Corruption.
  virtual Status read(void* out, int64_t n) = 0;
  // Skips n bytes forward (seek for files, decode-and-drop for compressed streams).
  virtual Status skip(int64_t n) = 0;
  // Called once the last voxel has been read. A gzip stream checks its trailer (CRC-32 and
  // length) only when it is decoded past the data; this decodes that far, so a checksum
  // mismatch is reported even when every byte needed came out.
  virtual Status finish() { return Status::Ok(); }
};

// The Status for a failed gzread on gz (zlib's own state): a checksum mismatch, damaged
// data, a stream cut short ("truncated") or an OS error. decoded: the bytes handed out.
Status gzip_status(gzFile gz, int64_t decoded);
// After the last needed byte: decodes one byte more, so that zlib checks the trailer.
Status gzip_finish(gzFile gz, int64_t decoded);

// A plain file from byte `offset` on. The caller has checked the file size.
Result<std::unique_ptr<ByteSource>> open_file_source(const std::string& path, int64_t offset);
// A gzip stream (zlib) that starts at byte `offset` of the file. Decoded lazily.
Result<std::unique_ptr<ByteSource>> open_gzip_source(const std::string& path, int64_t offset);

// The size of a regular file. NotFound when it does not exist, IoError otherwise.
Result<int64_t> file_size(const std::string& path);

// Bytes that dims of dtype need; InvalidArgument when a dim is < 1 or the product
// overflows (over 2^62 bytes). `what` names the file in the message.
Result<int64_t> volume_bytes(const std::string& what, const Dims3& dims, DataType dtype);

// Host byte order is little-endian on every platform voltree builds for; checked here.
constexpr bool kHostLittleEndian = __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__;

// Reverses the bytes of each of n values of `size` bytes (1: no-op), in place.
void byte_swap(void* data, int64_t n, size_t size);

// Streams planes out of `source`, which must be positioned at the first voxel. `name`
// (the path) prefixes every error message.
std::unique_ptr<VolumeReader> make_stream_reader(std::string name, VolumeInfo info,
                                                 bool data_big_endian,
                                                 std::unique_ptr<ByteSource> source);

// For formats with a header (NRRD, NIfTI): RawOptions may override the spacing; dims or
// a type given alongside must agree with the header (InvalidArgument otherwise).
Status apply_header_overrides(const std::string& path, const RawOptions& raw, VolumeInfo& info);

// The format openers; open_volume dispatches on the extension.
Result<std::unique_ptr<VolumeReader>> open_raw(const std::string& path, const RawOptions& raw);
Result<std::unique_ptr<VolumeReader>> open_nrrd(const std::string& path, const RawOptions& raw);
Result<std::unique_ptr<VolumeReader>> open_nifti(const std::string& path, const RawOptions& raw);
// A DICOM series: a folder, or one of its files (reader_dicom.cc, GDCM).
Result<std::unique_ptr<VolumeReader>> open_dicom(const std::string& path, const RawOptions& raw);
// True when the file has the DICOM preamble ("DICM" at byte 128).
bool looks_like_dicom(const std::string& path);
// A multi-page TIFF, or a folder of numbered TIFFs (reader_tiff.cc, libtiff).
Result<std::unique_ptr<VolumeReader>> open_tiff(const std::string& path, const RawOptions& raw);
// True when the folder holds a .tif or .tiff file.
bool folder_holds_tiff(const std::string& dir);

// Runs decode(k) for k in [0, n) on `threads` threads (0: one per core, at most 8): the
// files of a TIFF folder decode independently (libtiff is safe with one handle per
// thread; GDCM is not known to be, so DICOM slices decode one at a time). Returns the
// error of the lowest k that failed, as a serial loop would have.
Status decode_in_parallel(int64_t n, int threads, const std::function<Status(int64_t)>& decode);

// The readers' contract on read_planes(z0, nz): planes in increasing order, none past the
// volume. InvalidArgument naming `name` otherwise.
Status check_plane_range(const std::string& name, int64_t z0, int64_t nz, int64_t next_z, int64_t depth);

// Numbers compared by value, the rest by character: slice2 before slice10.
bool natural_less(const std::string& a, const std::string& b);
// The volume files of a folder (.nii, .nii.gz, .nrrd, .nhdr), in natural order.
std::vector<std::string> folder_volume_files(const std::string& dir);
// dim[4] of a NIfTI file (1 for a 3-D one).
Result<int64_t> nifti_time_steps(const std::string& path);
// The steps of a NRRD: the fourth size of a 4-D one (its time axis last), else 1.
Result<int64_t> nrrd_time_steps(const std::string& path);

// Lower-cased copy, and suffix test (extensions).
std::string lower(std::string s);
bool ends_with(const std::string& s, const std::string& suffix);

}  // namespace voltree::reader
