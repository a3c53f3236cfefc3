// Dispatch on a DataType to the C++ voxel type, and the integer "working" type that the
// Haar lifting runs in (f32 and f64 voxels are lifted as order-preserving integers, so the
// transform stays lossless on their bits). The one switch over the types: everything else
// that depends on a voxel's type goes through dispatch_dtype.
#pragma once

#include <cstdint>
#include <cstring>
#include <type_traits>

#include "storage/types.h"

namespace voltree {

// 128-bit integers (GCC and Clang): the lifting type of f64 voxels, whose order-preserving
// integers take all 64 bits, so that their details (up to 67 bits) are exact.
__extension__ typedef __int128 int128;

template <typename F>
decltype(auto) dispatch_dtype(DataType t, F&& f) {
  switch (t) {
    case DataType::kU8: return f(uint8_t{});
    case DataType::kU16: return f(uint16_t{});
    case DataType::kI16: return f(int16_t{});
    case DataType::kF32: return f(float{});
    case DataType::kI8: return f(int8_t{});
    case DataType::kU32: return f(uint32_t{});
    case DataType::kI32: return f(int32_t{});
    case DataType::kF64: return f(double{});
  }
  return f(uint8_t{});
}

template <typename T>
constexpr DataType dtype_of() {
  if constexpr (std::is_same_v<T, uint8_t>) return DataType::kU8;
  else if constexpr (std::is_same_v<T, uint16_t>) return DataType::kU16;
  else if constexpr (std::is_same_v<T, int16_t>) return DataType::kI16;
  else if constexpr (std::is_same_v<T, int8_t>) return DataType::kI8;
  else if constexpr (std::is_same_v<T, uint32_t>) return DataType::kU32;
  else if constexpr (std::is_same_v<T, int32_t>) return DataType::kI32;
  else if constexpr (std::is_same_v<T, double>) return DataType::kF64;
  else return DataType::kF32;
}

// The integer types of at most 16 bits: their values times 64 fit 32-bit integers, so the
// summaries go in integers exactly (summary_tables.h interpolate_parent_x64, import's
// quantiser table). u32 and i32 go in double, as the floats do (exact there too: a value
// times 64 is below 2^53).
template <typename T>
inline constexpr bool kSmallIntVoxel = std::is_integral_v<T> && sizeof(T) <= 2;
inline bool small_int_dtype(DataType t) {
  return dispatch_dtype(t, [](auto tag) { return kSmallIntVoxel<decltype(tag)>; });
}

// Working type of the lifting: wide enough for one level of details (3 more bits than
// the voxel: a difference per axis). 8-bit voxels lift in 16 bits (every value stays within
// +-1020 + 255, lossy thresholds included), so the decode kernels run twice as many lanes
// per vector as in 32 bits; 16-bit voxels in 32; 32-bit ones (u32, i32, f32) in 64; f64 in
// 128 (node_codec.cc codes those details as two 64-bit sections).
template <typename T>
using LiftInt = std::conditional_t<
    std::is_same_v<T, double>, int128,
    std::conditional_t<(sizeof(T) == 4), int64_t, std::conditional_t<(sizeof(T) == 1), int16_t, int32_t>>>;

// Voxel -> lifting integer. For floats, the IEEE bits mapped so that integer order is
// float order (negative floats have their magnitude bits flipped); the map is a bijection.
template <typename T>
inline LiftInt<T> to_lift(T v) {
  if constexpr (std::is_same_v<T, float>) {
    int32_t i;
    std::memcpy(&i, &v, 4);
    return i < 0 ? static_cast<int64_t>(i ^ 0x7fffffff) : static_cast<int64_t>(i);
  } else if constexpr (std::is_same_v<T, double>) {
    int64_t i;
    std::memcpy(&i, &v, 8);
    return static_cast<int128>(i < 0 ? i ^ INT64_MAX : i);
  } else {
    return static_cast<LiftInt<T>>(v);
  }
}

template <typename T>
inline T from_lift(LiftInt<T> w) {
  if constexpr (std::is_same_v<T, float>) {
    int32_t i = static_cast<int32_t>(w);
    if (i < 0) i ^= 0x7fffffff;
    float f;
    std::memcpy(&f, &i, 4);
    return f;
  } else if constexpr (std::is_same_v<T, double>) {
    int64_t i = static_cast<int64_t>(w);
    if (i < 0) i ^= INT64_MAX;
    double f;
    std::memcpy(&f, &i, 8);
    return f;
  } else {
    return static_cast<T>(w);
  }
}

template <typename T>
inline double to_double(T v) {
  return static_cast<double>(v);
}

}  // namespace voltree
