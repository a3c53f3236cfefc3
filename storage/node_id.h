// NodeId: a node of the wavelet tree, by level and block position.
//
//   bit 63      58 57                                                   0
//       +--------+------------------------------------------------------+
//       | level  |  Morton code: z18 y18 x18 ... z0 y0 x0  (19 bits/axis) |
//       +--------+------------------------------------------------------+
//
// Level 0 is the root. Encoded big-endian as an LMDB key, the ids of one level sort
// together and, within a level, in Morton (Z-curve) order, so that spatially close
// blocks are close in the B-tree. Stored on disk: do not change the encoding.
#pragma once

#include <cstdint>
#include <functional>
#include <string>

#include "storage/types.h"

namespace voltree {

class NodeId {
 public:
  static constexpr int kMaxLevels = 19;
  static constexpr int kBitsPerAxis = 19;

  constexpr NodeId() = default;
  constexpr explicit NodeId(uint64_t raw) : raw_(raw) {}
  static NodeId Make(int level, int64_t x, int64_t y, int64_t z);

  uint64_t raw() const { return raw_; }
  int level() const { return static_cast<int>(raw_ >> 58); }
  Int3 position() const;  // block coordinates within its level
  std::string ToString() const;  // "L2(3,1,0)"

  // 8 bytes, big-endian, for LMDB keys.
  void EncodeKey(uint8_t out[8]) const;
  static NodeId DecodeKey(const uint8_t in[8]);

  bool operator==(const NodeId&) const = default;
  bool operator<(const NodeId& o) const { return raw_ < o.raw_; }

 private:
  uint64_t raw_ = 0;
};

}  // namespace voltree

template <>
struct std::hash<voltree::NodeId> {
  size_t operator()(const voltree::NodeId& n) const noexcept {
    uint64_t x = n.raw() * 0x9E3779B97F4A7C15ull;
    return static_cast<size_t>(x ^ (x >> 29));
  }
};
