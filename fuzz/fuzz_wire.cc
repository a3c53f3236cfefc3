// The wire protocol as the daemon and the client decode it (client/protocol.h): a byte
// stream cut into frames by parse_frame_header, each payload handed to the decoder of
// its type, node ids of cuts and visibility checked and placed by NodeGeometry as the
// daemon does before it touches its tables. Nothing may read out of bounds, and what a
// decoder accepts must be what its encoder writes back.
#include <cstdint>
#include <cstdlib>
#include <vector>

#include "client/protocol.h"
#include "storage/layout.h"

using namespace voltree;
using namespace voltree::client::wire;

namespace {

void check(bool ok) {
  if (!ok) std::abort();
}

const NodeGeometry& geometry() {
  static const NodeGeometry g(Layout(Dims3{256, 256, 108}, Dims3{32, 32, 32}));
  return g;
}

void nodes(const uint64_t* raw, size_t stride, uint32_t count) {
  for (uint32_t i = 0; i < count; ++i) {
    uint64_t id;
    std::memcpy(&id, reinterpret_cast<const uint8_t*>(raw) + i * stride, 8);
    if (geometry().exists(id)) {
      Box3 b = geometry().world_box(id);
      check(b.lo.x <= b.hi.x && b.lo.y <= b.hi.y && b.lo.z <= b.hi.z);
    }
  }
}

void payload(const FrameHeader& h, const uint8_t* p, size_t n) {
  Reader r(p, n);
  switch (static_cast<MessageType>(h.type)) {
    case MessageType::kHello: {
      Hello m;
      (void)decode(r, &m);
      break;
    }
    case MessageType::kHelloReply: {
      HelloReply m;
      if (decode(r, &m)) {
        std::vector<uint8_t> back;
        Writer w(&back);
        encode(w, h.request, m);
        check(back.size() == kFrameHeaderBytes + n &&
              std::memcmp(back.data() + kFrameHeaderBytes, p, n) == 0);
      }
      break;
    }
    case MessageType::kOpen: {
      Open m;
      if (decode(r, &m)) check(m.path.size() <= kMaxPathBytes);
      break;
    }
    case MessageType::kOpenReply: {
      OpenReply m;
      (void)decode(r, &m);
      break;
    }
    case MessageType::kAcquire: {
      uint32_t dataset, count;
      const CutEntry* e = nullptr;
      if (decode_acquire(r, &dataset, &e, &count)) nodes(&e->node, sizeof(CutEntry), count);
      break;
    }
    case MessageType::kAcquireReply: {
      AcquireReply m;
      (void)decode(r, &m);
      break;
    }
    case MessageType::kReady: {
      uint32_t lease;
      std::vector<ReadyEntry> out;
      (void)decode_ready(r, &lease, &out);
      break;
    }
    case MessageType::kRelease: {
      uint32_t lease;
      (void)decode_release(r, &lease);
      break;
    }
    case MessageType::kPublishVisibility: {
      uint32_t dataset, count;
      const VisibilityEntry* e = nullptr;
      if (decode_visibility(r, &dataset, &e, &count)) {
        nodes(&e->node, sizeof(VisibilityEntry), count);
      }
      break;
    }
    case MessageType::kStats:
      break;
    case MessageType::kStatsReply: {
      std::vector<uint64_t> v;
      (void)decode_stats_reply(r, &v);
      break;
    }
    case MessageType::kError: {
      uint32_t code;
      std::string msg;
      if (decode_error(r, &code, &msg)) check(msg.size() <= kMaxMessageBytes);
      break;
    }
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  size_t off = 0;
  while (size - off >= kFrameHeaderBytes) {
    FrameHeader h;
    if (!parse_frame_header(data + off, &h)) break;  // the daemon closes the connection
    if (h.length > size - off - kFrameHeaderBytes) break;  // waits for the rest
    // A copy of exactly the payload: reading past it shows up under ASan.
    std::vector<uint8_t> p(data + off + kFrameHeaderBytes, data + off + kFrameHeaderBytes + h.length);
    payload(h, p.data(), p.size());
    off += kFrameHeaderBytes + h.length;
  }
  return 0;
}
