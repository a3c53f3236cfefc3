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

// The Morton code's bit moves, branch-free (a handful of shifts and masks instead of a
// loop over 19 bits): the low 19 bits of v to every third bit from bit 0, and back.
constexpr uint64_t morton_spread3(uint64_t v) {
  v &= (1ull << 19) - 1;
  v = (v | (v << 32)) & 0x001f00000000ffffull;
  v = (v | (v << 16)) & 0x001f0000ff0000ffull;
  v = (v | (v << 8)) & 0x100f00f00f00f00full;
  v = (v | (v << 4)) & 0x10c30c30c30c30c3ull;
  v = (v | (v << 2)) & 0x1249249249249249ull;
  return v;
}
constexpr uint64_t morton_compact3(uint64_t m) {
  m &= 0x1249249249249249ull;
  m = (m ^ (m >> 2)) & 0x10c30c30c30c30c3ull;
  m = (m ^ (m >> 4)) & 0x100f00f00f00f00full;
  m = (m ^ (m >> 8)) & 0x001f0000ff0000ffull;
  m = (m ^ (m >> 16)) & 0x001f00000000ffffull;
  m = (m ^ (m >> 32)) & 0x00000000001fffffull;
  return m & ((1ull << 19) - 1);
}

class NodeId {
 public:
  static constexpr int kMaxLevels = 19;
  static constexpr int kBitsPerAxis = 19;

  constexpr NodeId() = default;
  constexpr explicit NodeId(uint64_t raw) : raw_(raw) {}
  static NodeId Make(int level, int64_t x, int64_t y, int64_t z) {
    return NodeId((static_cast<uint64_t>(level) << 58) | morton_spread3(static_cast<uint64_t>(x)) |
                  (morton_spread3(static_cast<uint64_t>(y)) << 1) |
                  (morton_spread3(static_cast<uint64_t>(z)) << 2));
  }

  uint64_t raw() const { return raw_; }
  int level() const { return static_cast<int>(raw_ >> 58); }
  Int3 position() const {  // block coordinates within its level
    const uint64_t m = raw_ & ((1ull << 58) - 1);
    return {static_cast<int64_t>(morton_compact3(m)), static_cast<int64_t>(morton_compact3(m >> 1)),
            static_cast<int64_t>(morton_compact3(m >> 2))};
  }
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
