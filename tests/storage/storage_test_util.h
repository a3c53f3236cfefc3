// Helpers shared by the storage tests: synthetic volumes on disk, imports into temp dirs.
#pragma once

#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "storage/block_source.h"
#include "storage/import.h"
#include "storage/reconstruct.h"
#include "storage/store.h"
#include "storage/voxel.h"

namespace voltree::testing {

// A fresh directory under the system temp dir, removed at destruction.
class TempDir {
 public:
  TempDir() {
    char tmpl[] = "/tmp/voltree-test-XXXXXX";
    path_ = mkdtemp(tmpl);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  std::string operator/(const std::string& name) const { return path_ + "/" + name; }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

// Writes a raw volume of smooth structure plus noise plus a constant region (so there are
// empty blocks), in `t`, x fastest, little-endian. Returns the bytes written.
inline std::vector<char> make_volume(Dims3 d, DataType t, uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0, 1);
  std::vector<char> bytes(static_cast<size_t>(d.count()) * dtype_size(t));
  dispatch_dtype(t, [&](auto tag) {
    using T = decltype(tag);
    T* v = reinterpret_cast<T*>(bytes.data());
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          double s;
          if (x < d.x / 3) {
            s = 7;  // a constant slab: empty blocks
          } else {
            s = 100 + 60 * std::sin(x * 0.3) * std::cos(y * 0.2) + 40 * std::sin(z * 0.15) + 8 * noise(rng);
          }
          T out;
          if constexpr (std::is_same_v<T, float>) out = static_cast<float>(s * 0.37 - 20);
          else if constexpr (std::is_same_v<T, double>) out = s * 3.7e-4 - 0.02;
          else if constexpr (std::is_same_v<T, int16_t>) out = static_cast<T>(s * 20 - 2000);
          else if constexpr (std::is_same_v<T, uint16_t>) out = static_cast<T>(s * 200);
          else if constexpr (std::is_same_v<T, uint32_t>) out = static_cast<T>(std::clamp(s, 0.0, 210.0) * 2e7);
          else if constexpr (std::is_same_v<T, int32_t>) out = static_cast<T>(std::clamp(s, 0.0, 210.0) * 2e7 - 2e9);
          else if constexpr (std::is_same_v<T, int8_t>) out = static_cast<T>(std::clamp(s - 128, -128.0, 127.0));
          else out = static_cast<T>(std::clamp(s, 0.0, 255.0));
          v[(z * d.y + y) * d.x + x] = out;
        }
  });
  return bytes;
}

inline void write_file(const std::string& path, const std::vector<char>& bytes) {
  FILE* f = std::fopen(path.c_str(), "wb");
  std::fwrite(bytes.data(), 1, bytes.size(), f);
  std::fclose(f);
}

inline std::vector<char> read_file(const std::string& path) {
  std::vector<char> b;
  FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) return b;
  std::fseek(f, 0, SEEK_END);
  b.resize(static_cast<size_t>(std::ftell(f)));
  std::fseek(f, 0, SEEK_SET);
  size_t got = std::fread(b.data(), 1, b.size(), f);
  b.resize(got);
  std::fclose(f);
  return b;
}

// Reconstructs every valid voxel of level `level` into a dense array.
inline std::vector<char> reconstruct_level(const Store& s, int level) {
  const Layout& L = s.layout();
  const size_t ts = dtype_size(s.meta().dtype);
  const Dims3 d = L.level_dims(level), b = L.block();
  std::vector<char> out(static_cast<size_t>(d.count()) * ts);
  auto src = make_local_block_source(s, size_t{64} << 20);
  auto lease = src->acquire(L.level_nodes(level));
  EXPECT_TRUE(lease.ok()) << lease.status().ToString();
  if (!lease.ok()) return out;
  for (const BlockView& v : (*lease)->ready()) {
    Box3 t = L.valid_tile(v.id);
    for (int64_t z = t.lo.z; z < t.hi.z; ++z)
      for (int64_t y = t.lo.y; y < t.hi.y; ++y)
        std::memcpy(out.data() + ((z * d.y + y) * d.x + t.lo.x) * ts,
                    static_cast<const char*>(v.voxels) +
                        apron_index(b, 0, y - t.lo.y, z - t.lo.z) * ts,
                    (t.hi.x - t.lo.x) * ts);
  }
  return out;
}

inline Status import_file(const std::string& input, const RawOptions& raw, const std::string& out,
                          ImportOptions opt = {}) {
  ImportReport rep;
  opt.threads = 2;
  return import_volume([&]() { return open_volume(input, raw); }, out, opt, &rep);
}

// Writes `bytes` (dims, type t) as NAME.raw in dir, imports it as NAME.voltree, opens it.
inline Result<std::unique_ptr<Store>> import_bytes(const TempDir& dir, const std::string& name,
                                                   const std::vector<char>& bytes, Dims3 dims, DataType t,
                                                   ImportOptions opt = {}) {
  write_file(dir / (name + ".raw"), bytes);
  RawOptions raw;
  raw.dims = dims;
  raw.dtype = t;
  RETURN_IF_ERROR(import_file(dir / (name + ".raw"), raw, dir / (name + ".voltree"), opt));
  return Store::Open(dir / (name + ".voltree"));
}

// A synthetic volume (make_volume) and its block shape, for parameterised tests.
struct VolumeCase {
  DataType type;
  Dims3 dims, block;
};
// Imports make_volume(c.dims, c.type, seed) with c.block as NAME.voltree; *bytes gets the input.
inline Result<std::unique_ptr<Store>> import_case(const TempDir& dir, const VolumeCase& c, uint32_t seed,
                                                  std::vector<char>* bytes, const std::string& name = "v") {
  *bytes = make_volume(c.dims, c.type, seed);
  ImportOptions opt;
  opt.block = c.block;
  return import_bytes(dir, name, *bytes, c.dims, c.type, opt);
}

inline std::string voltree_bin() { return std::string(VOLTREE_BIN_DIR) + "/tools/voltree"; }
inline std::string samples_dir() { return std::string(VOLTREE_SOURCE_DIR) + "/data/samples"; }

// A box of the CT sample (data/samples/cranium.raw, 256x256x108 i16): w x h x d voxels
// from (x0, y0, z0), x fastest. Empty when the sample is missing.
inline std::vector<int16_t> ct_crop(int x0, int y0, int z0, int w, int h, int d) {
  std::FILE* f = std::fopen((samples_dir() + "/cranium.raw").c_str(), "rb");
  std::vector<int16_t> all(256 * 256 * 108);
  const bool whole = f && std::fread(all.data(), 2, all.size(), f) == all.size();
  if (f) std::fclose(f);
  if (!whole) return {};
  std::vector<int16_t> crop;
  for (int z = 0; z < d; ++z)
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) crop.push_back(all[(static_cast<size_t>(z0 + z) * 256 + y0 + y) * 256 + x0 + x]);
  return crop;
}

}  // namespace voltree::testing
