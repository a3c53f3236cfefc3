// Basic value types shared by every module: voxel types, 3-vectors, boxes.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

namespace voltree {

// Voxel type of a volume. Values are stored on disk (store meta, by name) and on the wire
// (protocol.h, by number): do not change them; new types take new numbers.
enum class DataType : uint8_t {
  kU8 = 1, kU16 = 2, kI16 = 3, kF32 = 4,
  kI8 = 5, kU32 = 6, kI32 = 7, kF64 = 8,
};

size_t dtype_size(DataType t);
const char* dtype_name(DataType t);  // "u8", "u16", "i16", "f32", "i8", "u32", "i32", "f64"
// The short names above and the C / NRRD ones ("uint32", "int8", "double", "float64", ...).
std::optional<DataType> parse_dtype(std::string_view s);
// The NRRD "type:" name of t ("uint8", "int32", "double", ...).
const char* dtype_nrrd_name(DataType t);
// Whether a byte is a DataType this build knows (the wire and damaged stores).
bool dtype_known(uint8_t v);
// The type names for usage texts: "u8|u16|i16|f32|i8|u32|i32|f64".
const char* dtype_choices();

// Integer 3-vector: dimensions, voxel coordinates, block grid positions.
struct Dims3 {
  int64_t x = 0, y = 0, z = 0;
  int64_t count() const { return x * y * z; }
  int64_t operator[](int a) const { return a == 0 ? x : (a == 1 ? y : z); }
  int64_t& operator[](int a) { return a == 0 ? x : (a == 1 ? y : z); }
  bool operator==(const Dims3&) const = default;
  std::string ToString() const;  // "256x256x108"
};
using Int3 = Dims3;

// Parses "XxYxZ" (also "N" meaning NxNxN for block shapes).
std::optional<Dims3> parse_dims(std::string_view s, bool allow_single = false);

// The one parser of byte sizes on every command line: "123", "64K", "512M", "1.5G", "2T",
// binary units, any case, an optional "B"/"iB" ("512MiB", "2gb"). Nullopt when malformed,
// negative or past 2^64.
std::optional<uint64_t> parse_bytes(std::string_view s);

// The one parser of image sizes "WxH" (or "WXH"): both sides in [1, 16384].
struct Size2 {
  int w = 0, h = 0;
};
std::optional<Size2> parse_wxh(std::string_view s);

struct Vec3 {
  double x = 0, y = 0, z = 0;
  double operator[](int a) const { return a == 0 ? x : (a == 1 ? y : z); }
  double& operator[](int a) { return a == 0 ? x : (a == 1 ? y : z); }
};

// Half-open integer box [lo, hi).
struct Box3 {
  Int3 lo, hi;
  Dims3 size() const { return {hi.x - lo.x, hi.y - lo.y, hi.z - lo.z}; }
  bool empty() const { return hi.x <= lo.x || hi.y <= lo.y || hi.z <= lo.z; }
};

}  // namespace voltree
