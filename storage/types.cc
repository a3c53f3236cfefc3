#include "storage/types.h"

#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdlib>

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
    if (p == end || n == 3) break;  // no separator after the last side ("8x8x8x")
    if (*p != 'x' && *p != 'X') return std::nullopt;
    ++p;
  }
  if (p != end) return std::nullopt;
  if (n == 1 && allow_single) return Dims3{v[0], v[0], v[0]};
  if (n != 3) return std::nullopt;
  return Dims3{v[0], v[1], v[2]};
}

std::optional<uint64_t> parse_bytes(std::string_view s) {
  double v = 0;
  auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), v);  // decimal only: no "0x"
  if (ec != std::errc() || !std::isfinite(v) || v < 0) return std::nullopt;
  std::string unit(end, s.data() + s.size());
  for (auto& ch : unit) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
  if (unit.size() > 1 && unit.back() == 'b') unit.pop_back();  // "mb", "mib"
  if (unit.size() > 1 && unit.back() == 'i') unit.pop_back();
  int shift = 0;
  if (unit.empty() || unit == "b") shift = 0;
  else if (unit == "k") shift = 10;
  else if (unit == "m") shift = 20;
  else if (unit == "g") shift = 30;
  else if (unit == "t") shift = 40;
  else return std::nullopt;
  double bytes = std::ldexp(v, shift);
  if (bytes >= 18446744073709551616.0) return std::nullopt;
  return static_cast<uint64_t>(bytes);
}

std::optional<Size2> parse_wxh(std::string_view s) {
  int v[2];
  const char* p = s.data();
  const char* end = s.data() + s.size();
  for (int i = 0; i < 2; ++i) {
    auto [q, ec] = std::from_chars(p, end, v[i]);
    if (ec != std::errc() || v[i] < 1 || v[i] > 16384) return std::nullopt;
    p = q;
    if (i == 0) {
      if (p == end || (*p != 'x' && *p != 'X')) return std::nullopt;
      ++p;
    }
  }
  if (p != end) return std::nullopt;
  return Size2{v[0], v[1]};
}

}  // namespace voltree
