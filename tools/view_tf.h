// voltree view: noticing that a --tf FILE changed on disk (its modification time or size,
// polled once a loop).
#pragma once

#include <filesystem>
#include <string>

#include <cstdint>

namespace voltree::tools {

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
