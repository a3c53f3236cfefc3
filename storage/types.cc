#include "storage/types.h"

#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdlib>

namespace voltree {

namespace {
// The one table of the types' names and sizes.
struct TypeNames {
  DataType t;
  size_t size;
  const char* name;
  const char* nrrd;  // the NRRD type name voltree writes (synth's .nhdr)
  const char* alias[3];
};
constexpr TypeNames kTypes[] = {
    {DataType::kU8, 1, "u8", "uint8", {"uint8", nullptr, nullptr}},
    {DataType::kU16, 2, "u16", "uint16", {"uint16", nullptr, nullptr}},
    {DataType::kI16, 2, "i16", "int16", {"int16", nullptr, nullptr}},
    {DataType::kF32, 4, "f32", "float", {"float", "float32", nullptr}},
    {DataType::kI8, 1, "i8", "int8", {"int8", nullptr, nullptr}},
    {DataType::kU32, 4, "u32", "uint32", {"uint32", nullptr, nullptr}},
    {DataType::kI32, 4, "i32", "int32", {"int32", nullptr, nullptr}},
    {DataType::kF64, 8, "f64", "double", {"double", "float64", nullptr}},
};
const TypeNames* find_type(DataType t) {
  for (const TypeNames& n : kTypes)
    if (n.t == t) return &n;
  return nullptr;
}
}  // namespace

size_t dtype_size(DataType t) {
  const TypeNames* n = find_type(t);
  return n ? n->size : 0;
}

const char* dtype_name(DataType t) {
  const TypeNames* n = find_type(t);
  return n ? n->name : "?";
}

std::optional<DataType> parse_dtype(std::string_view s) {
  for (const TypeNames& n : kTypes) {
    if (s == n.name) return n.t;
    for (const char* a : n.alias)
      if (a && s == a) return n.t;
  }
  return std::nullopt;
}

const char* dtype_nrrd_name(DataType t) {
  const TypeNames* n = find_type(t);
  return n ? n->nrrd : "?";
}

bool dtype_known(uint8_t v) { return find_type(static_cast<DataType>(v)) != nullptr; }

const char* dtype_choices() { return "u8|u16|i16|f32|i8|u32|i32|f64"; }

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
