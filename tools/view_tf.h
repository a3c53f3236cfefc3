// voltree view's transfer functions: loading one in the store's units, and noticing that a
// --tf FILE changed on disk (its modification time or size, polled).
#pragma once

#include <filesystem>
#include <string>

#include "storage/status.h"
#include "storage/store.h"
#include "storage/transfer_function.h"

namespace voltree::tools {

// A preset name or a ParaView JSON file, mapped from data units to the store's.
inline Result<TransferFunction> load_stored_tf(const std::string& name, const StoreMeta& meta) {
  ASSIGN_OR_RETURN(TransferFunction tf, TransferFunction::Load(name));
  return tf.in_stored_units(meta.scale_slope, meta.scale_inter);
}

class TfFileWatch {
 public:
  // A name that is no file (a preset) is never changed.
  explicit TfFileWatch(std::string path) : path_(std::move(path)) { changed(); }
  // Whether the file differs from the last call's (modification time or size); a file that
  // is gone or half-written is left for a later call.
  bool changed() {
    std::error_code ec;
    if (!std::filesystem::is_regular_file(path_, ec)) return false;
    const auto mtime = std::filesystem::last_write_time(path_, ec);
    if (ec) return false;
    const auto size = std::filesystem::file_size(path_, ec);
    if (ec) return false;
    const bool differs = seen_ && (mtime != mtime_ || size != size_);
    seen_ = true;
    mtime_ = mtime;
    size_ = size;
    return differs;
  }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  bool seen_ = false;
  std::filesystem::file_time_type mtime_{};
  uintmax_t size_ = 0;
};

}  // namespace voltree::tools
