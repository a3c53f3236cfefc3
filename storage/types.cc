#include "storage/types.h"

#include <charconv>

namespace voltree {

size_t dtype_size(DataType t) {
  switch (t) {
    case DataType::kU8: return 1;
    case DataType::kU16: return 2;
    case DataType::kI16: return 2;
    case DataType::kF32: return 4;
  }
  return 0;
}

const char* dtype_name(DataType t) {
  switch (t) {
    case DataType::kU8: return "u8";
    case DataType::kU16: return "u16";
    case DataType::kI16: return "i16";
    case DataType::kF32: return "f32";
  }
  return "?";
}

std::optional<DataType> parse_dtype(std::string_view s) {
  if (s == "u8" || s == "uint8") return DataType::kU8;
  if (s == "u16" || s == "uint16") return DataType::kU16;
  if (s == "i16" || s == "int16") return DataType::kI16;
  if (s == "f32" || s == "float" || s == "float32") return DataType::kF32;
  return std::nullopt;
}

std::string Dims3::ToString() const {
  return std::to_string(x) + "x" + std::to_string(y) + "x" + std::to_string(z);
}

std::optional<Dims3> parse_dims(std::string_view s, bool allow_single) {
  int64_t v[3];
  int n = 0;
  const char* p = s.data();
  const char* end = s.data() + s.size();
  while (n < 3) {
    auto [q, ec] = std::from_chars(p, end, v[n]);
    if (ec != std::errc() || v[n] <= 0) return std::nullopt;
    ++n;
    p = q;
    if (p == end) break;
    if (*p != 'x' && *p != 'X') return std::nullopt;
    ++p;
  }
  if (p != end) return std::nullopt;
  if (n == 1 && allow_single) return Dims3{v[0], v[0], v[0]};
  if (n != 3) return std::nullopt;
  return Dims3{v[0], v[1], v[2]};
}

}  // namespace voltree
