#include "storage/node_id.h"

namespace voltree {
namespace {

uint64_t spread3(uint64_t v) {  // 19 bits -> every third bit
  uint64_t r = 0;
  for (int i = 0; i < NodeId::kBitsPerAxis; ++i) r |= ((v >> i) & 1ull) << (3 * i);
  return r;
}

int64_t compact3(uint64_t m) {
  uint64_t r = 0;
  for (int i = 0; i < NodeId::kBitsPerAxis; ++i) r |= ((m >> (3 * i)) & 1ull) << i;
  return static_cast<int64_t>(r);
}

}  // namespace

NodeId NodeId::Make(int level, int64_t x, int64_t y, int64_t z) {
  uint64_t m = spread3(static_cast<uint64_t>(x)) | (spread3(static_cast<uint64_t>(y)) << 1) |
               (spread3(static_cast<uint64_t>(z)) << 2);
  return NodeId((static_cast<uint64_t>(level) << 58) | m);
}

Int3 NodeId::position() const {
  uint64_t m = raw_ & ((1ull << 58) - 1);
  return {compact3(m), compact3(m >> 1), compact3(m >> 2)};
}

std::string NodeId::ToString() const {
  Int3 p = position();
  return "L" + std::to_string(level()) + "(" + std::to_string(p.x) + "," + std::to_string(p.y) +
         "," + std::to_string(p.z) + ")";
}

void NodeId::EncodeKey(uint8_t out[8]) const {
  for (int i = 0; i < 8; ++i) out[i] = static_cast<uint8_t>(raw_ >> (56 - 8 * i));
}

NodeId NodeId::DecodeKey(const uint8_t in[8]) {
  uint64_t r = 0;
  for (int i = 0; i < 8; ++i) r = (r << 8) | in[i];
  return NodeId(r);
}

}  // namespace voltree
