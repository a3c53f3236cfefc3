#include "storage/node_id.h"

namespace voltree {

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
