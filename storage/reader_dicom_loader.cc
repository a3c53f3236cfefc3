// open_dicom without GDCM in the program: the DICOM reader is the module
// libvoltree_dicom.so (storage/dicom/reader_dicom.cc), loaded on the first DICOM input.
// Linked in, GDCM builds its dictionaries at every process start (~70 ms: `voltree
// --version` took 83 ms against voltreed's 8), which every command paid, DICOM or not.
#include <dlfcn.h>
#include <unistd.h>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <mutex>

#include "storage/reader_stream.h"

namespace voltree::reader {
namespace {

using OpenDicom = Result<std::unique_ptr<VolumeReader>> (*)(const std::string&, const RawOptions&);

constexpr const char* kModule = "libvoltree_dicom.so";

// Next to the running program first (an installed voltree), then where the build put it.
std::vector<std::string> module_candidates() {
  std::vector<std::string> out;
  std::error_code ec;
  const std::filesystem::path exe = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (!ec) out.push_back((exe.parent_path() / kModule).string());
#ifdef VOLTREE_DICOM_MODULE
  out.push_back(VOLTREE_DICOM_MODULE);
#endif
  return out;
}

struct Loaded {
  OpenDicom open = nullptr;
  std::string error;
};

Loaded load_module() {
  Loaded l;
  std::string tried;
  for (const std::string& path : module_candidates()) {
    void* handle = ::dlopen(path.c_str(), RTLD_NOW | RTLD_LOCAL);
    if (handle == nullptr) {
      const char* why = ::dlerror();
      if (std::filesystem::exists(path)) tried += "; " + path + ": " + (why ? why : "dlopen failed");
      continue;
    }
    auto entry = reinterpret_cast<void* (*)()>(::dlsym(handle, "voltree_dicom_open_function"));
    if (entry == nullptr) {
      tried += "; " + path + ": no voltree_dicom_open_function";
      continue;
    }
    l.open = reinterpret_cast<OpenDicom>(entry());
    return l;  // kept loaded to the end of the process
  }
  l.error = std::string("reading DICOM needs ") + kModule + " (GDCM), built with voltree; not found next to the program" +
            tried;
  return l;
}

}  // namespace

bool looks_like_dicom(const std::string& path) {
  char magic[4] = {};
  FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) return false;
  const bool ok = std::fseek(f, 128, SEEK_SET) == 0 && std::fread(magic, 1, 4, f) == 4;
  std::fclose(f);
  return ok && std::memcmp(magic, "DICM", 4) == 0;
}

Result<std::unique_ptr<VolumeReader>> open_dicom(const std::string& path, const RawOptions& raw) {
  static const Loaded loaded = load_module();  // once, thread-safe
  if (loaded.open == nullptr) return Status::Unavailable(loaded.error);
  return loaded.open(path, raw);
}

}  // namespace voltree::reader
