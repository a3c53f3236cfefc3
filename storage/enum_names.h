// One table of names per enum, for both directions (the name a flag, a JSON field or a
// log line shows, and the parse of it), so that the two cannot drift apart.
#pragma once

#include <array>
#include <optional>
#include <string_view>
#include <utility>

namespace voltree {

template <typename E, size_t N>
using EnumNames = std::array<std::pair<E, const char*>, N>;

// "?" for a value the table lacks.
template <typename E, size_t N>
constexpr const char* enum_name(const EnumNames<E, N>& names, E value) {
  for (const auto& [v, name] : names) {
    if (v == value) return name;
  }
  return "?";
}

template <typename E, size_t N>
constexpr std::optional<E> parse_enum(const EnumNames<E, N>& names, std::string_view text) {
  for (const auto& [v, name] : names) {
    if (text == name) return v;
  }
  return std::nullopt;
}

}  // namespace voltree
