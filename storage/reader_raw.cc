// Headerless raw volumes: dims and type come from the caller (--dims, --type), the file
// must be exactly header_bytes + dims * size bytes long, so that a wrong --dims or --type
// is caught before anything is imported rather than producing a plausible-looking store.
#include <cmath>

#include "storage/reader_stream.h"

namespace voltree::reader {

Result<std::unique_ptr<VolumeReader>> open_raw(const std::string& path, const RawOptions& raw) {
  if (!raw.dims) {
    return Status::InvalidArgument(path + ": a raw volume needs its dimensions (--dims XxYxZ)");
  }
  if (!raw.dtype) {
    return Status::InvalidArgument(path + ": a raw volume needs its voxel type (--type " + dtype_choices() + ")");
  }
  if (raw.header_bytes < 0) {
    return Status::InvalidArgument(path + ": header bytes " + std::to_string(raw.header_bytes) +
                                   " must be >= 0");
  }
  VolumeInfo info;
  info.dims = *raw.dims;
  info.dtype = *raw.dtype;
  info.format = "raw";
  info.files = {path};
  ASSIGN_OR_RETURN(int64_t need, volume_bytes(path, info.dims, info.dtype));
  ASSIGN_OR_RETURN(int64_t size, file_size(path));
  if (size - raw.header_bytes != need) {
    std::string msg = path + ": file is " + std::to_string(size) + " bytes, but " +
                      info.dims.ToString() + " " + dtype_name(info.dtype) + " needs " +
                      std::to_string(need);
    if (raw.header_bytes > 0) msg += " after a " + std::to_string(raw.header_bytes) + "-byte header";
    // A hint for the commonest mistakes: a wrong z or a wrong type.
    const int64_t plane = info.dims.x * info.dims.y * static_cast<int64_t>(dtype_size(info.dtype));
    const int64_t data = size - raw.header_bytes;
    if (data > 0 && data % plane == 0) {
      msg += " (the file holds " + std::to_string(data / plane) + " planes of " +
             std::to_string(info.dims.x) + "x" + std::to_string(info.dims.y) + " " +
             dtype_name(info.dtype) + ")";
    }
    return Status::InvalidArgument(msg);
  }
  RawOptions spacing_only;  // dims and type came from raw itself
  spacing_only.spacing = raw.spacing;
  RETURN_IF_ERROR(apply_header_overrides(path, spacing_only, info));
  ASSIGN_OR_RETURN(auto source, open_file_source(path, raw.header_bytes));
  return make_stream_reader(path, info, raw.big_endian, std::move(source));
}

}  // namespace voltree::reader
