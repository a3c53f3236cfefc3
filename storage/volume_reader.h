// Volume readers: raw, NRRD (raw and gzip encodings), NIfTI-1 and -2 (.nii, .nii.gz), DICOM series,
// TIFF stacks.
// Every reader streams: it hands out z-planes in increasing order and never holds the
// whole volume. Bad input (truncated file, dims that disagree with the file size, unknown
// type) is reported as a Status with one clear line, never a crash.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "storage/status.h"
#include "storage/orientation.h"
#include "storage/types.h"

namespace voltree {

struct VolumeInfo {
  Dims3 dims;                      // voxels, x fastest
  DataType dtype = DataType::kU8;  // values handed out in host (little-endian) order
  Vec3 spacing{1, 1, 1};           // physical size of a voxel (mm)
  std::string format;              // "raw", "nrrd", "nifti"
  // The file's scaling (NIfTI scl_slope, scl_inter): data value = slope * stored + inter.
  // The reader hands out the stored values; slope 1, inter 0 when the file has none.
  double scale_slope = 1, scale_inter = 0;
  // The file's placement in world space (NIfTI qform/sform); absent (codes 0) otherwise.
  Orientation orientation;
  // The files the reader reads (a header and its data file, or one file), so that a
  // writer can refuse to replace its own input.
  std::vector<std::string> files;
  // What the reader assumed for a bad header field, one line each ("pixdim[1] is 0:
  // spacing 1 used"); the import passes them on (ImportReport::warnings).
  std::vector<std::string> warnings;
};

class VolumeReader {
 public:
  virtual ~VolumeReader() = default;
  virtual const VolumeInfo& info() const = 0;
  // Reads planes [z0, z0 + nz) into out (nz * dims.x * dims.y values of info().dtype,
  // host byte order). REQUIRES: z0 >= the end of the previous read (readers stream, so
  // planes are read in increasing order; a gap is skipped), z0 + nz <= dims.z.
  virtual Status read_planes(int64_t z0, int64_t nz, void* out) = 0;
};

// Options for headerless raw files (and overrides for the others).
struct RawOptions {
  std::optional<Dims3> dims;
  std::optional<DataType> dtype;
  bool big_endian = false;
  std::optional<Vec3> spacing;
  int64_t header_bytes = 0;  // bytes to skip at the start of a raw file
  std::string dicom_series;  // a folder of several DICOM series: the Series Instance UID to read
  int decode_threads = 0;    // a folder of TIFFs: threads decoding its files (0: a core each; DICOM: one)
  int time_step = -1;        // a time series (4-D NIfTI, a folder of volumes): the step to read
};

// Opens a volume; the format comes from the extension (.raw/.bin/.dat need raw.dims and
// raw.dtype; .nrrd/.nhdr; .nii/.nii.gz; .tif/.tiff: its pages; .dcm or a file with the
// DICOM preamble: its series) or, for a folder, from what it holds (numbered TIFFs, else a
// DICOM series).
Result<std::unique_ptr<VolumeReader>> open_volume(const std::string& path, const RawOptions& raw);

// The time steps of an input: dim[4] of a NIfTI, the fourth size of a 4-D NRRD, the files of a folder of volumes (.nii,
// .nii.gz, .nrrd, .nhdr, in natural order), 1 for everything else. An input of several
// steps opens only with raw.time_step set (storage/series.h imports each step).
Result<int64_t> count_time_steps(const std::string& path);

}  // namespace voltree
