// The volume header readers on hostile files (`voltree import`): the first byte picks the
// format, the rest is the file. A header gives a reader or a Status, never a crash; a
// small volume's planes are read too (gzip, byte skips, endianness). NRRD headers may name
// a detached data file: run with stdin at /dev/null (fuzz/run.sh does).
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "storage/volume_reader.h"
#include "storage/voxel.h"

using namespace voltree;

namespace {

// In memory (/dev/shm) where there is one: a file is written, opened and removed per input.
const std::string& scratch_dir() {
  static const std::string d = [] {
    std::error_code ec;
    const char* base = std::filesystem::is_directory("/dev/shm", ec) ? "/dev/shm" : "/tmp";
    std::string p = std::string(base) + "/voltree-fuzz-" + std::to_string(::getpid());
    std::filesystem::create_directories(p);
    return p;
  }();
  return d;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  static const char* const ext[] = {".nrrd", ".nhdr", ".nii", ".nii.gz"};
  const std::string path = scratch_dir() + "/in" + ext[data[0] % 4];
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) return 0;
  std::fwrite(data + 1, 1, size - 1, f);
  std::fclose(f);
  auto r = open_volume(path, RawOptions{});
  if (r.ok()) {
    const VolumeInfo& info = (*r)->info();
    const int64_t plane = info.dims.x * info.dims.y * static_cast<int64_t>(dtype_size(info.dtype));
    if (plane > 0 && plane * info.dims.z <= (int64_t{256} << 10)) {  // gzip, skips, swaps: all in 256 KiB
      std::vector<char> buf(static_cast<size_t>(plane));
      for (int64_t z = 0; z < info.dims.z; ++z) {
        if (!(*r)->read_planes(z, 1, buf.data()).ok()) break;
      }
    }
  }
  std::remove(path.c_str());
  return 0;
}
