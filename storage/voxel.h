// Dispatch on a DataType to the C++ voxel type, and the integer "working" type that the
// Haar lifting runs in (f32 voxels are lifted as order-preserving integers, so the
// transform stays lossless on their bits).
#pragma once

#include <cstdint>
#include <cstring>
#include <type_traits>

#include "storage/types.h"

namespace voltree {

template <typename F>
decltype(auto) dispatch_dtype(DataType t, F&& f) {
  switch (t) {
    case DataType::kU8: return f(uint8_t{});
    case DataType::kU16: return f(uint16_t{});
    case DataType::kI16: return f(int16_t{});
    case DataType::kF32: return f(float{});
  }
  return f(uint8_t{});
}

// Working type of the lifting: wide enough for 3 levels of differences. u8 voxels lift in
// 16 bits (every value stays within +-1020 + 255, lossy thresholds included), so the decode
// kernels run twice as many lanes per vector as in 32 bits; the coefficients are the same.
template <typename T>
using LiftInt = std::conditional_t<std::is_same_v<T, float>, int64_t,
                                   std::conditional_t<std::is_same_v<T, uint8_t>, int16_t, int32_t>>;

// Voxel -> lifting integer. For floats, the IEEE bits mapped so that integer order is
// float order (negative floats have their magnitude bits flipped); the map is a bijection.
template <typename T>
inline LiftInt<T> to_lift(T v) {
  if constexpr (std::is_same_v<T, float>) {
    int32_t i;
    std::memcpy(&i, &v, 4);
    return i < 0 ? static_cast<int64_t>(i ^ 0x7fffffff) : static_cast<int64_t>(i);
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
  } else {
    return static_cast<T>(w);
  }
}

template <typename T>
inline double to_double(T v) {
  return static_cast<double>(v);
}

}  // namespace voltree

namespace voltree {
template <typename T>
constexpr DataType dtype_of() {
  if constexpr (std::is_same_v<T, uint8_t>) return DataType::kU8;
  else if constexpr (std::is_same_v<T, uint16_t>) return DataType::kU16;
  else if constexpr (std::is_same_v<T, int16_t>) return DataType::kI16;
  else return DataType::kF32;
}
}  // namespace voltree
