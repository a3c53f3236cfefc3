// The wire codec and the id checks of client/protocol.h.
#include "client/protocol.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <limits>
#include <random>

#include "storage/layout.h"

namespace voltree::client::wire {
namespace {

// Splits one encoded frame into header + payload reader.
struct Parsed {
  FrameHeader h;
  std::vector<uint8_t> payload;
};
Parsed parse(const std::vector<uint8_t>& bytes) {
  Parsed p;
  EXPECT_GE(bytes.size(), kFrameHeaderBytes);
  EXPECT_TRUE(parse_frame_header(bytes.data(), &p.h));
  EXPECT_EQ(bytes.size(), kFrameHeaderBytes + p.h.length);
  p.payload.assign(bytes.begin() + kFrameHeaderBytes, bytes.end());
  return p;
}

TEST(Protocol, FrameHeaderLayout) {
  std::vector<uint8_t> b;
  Writer w(&b);
  encode(w, 0x01020304u, Hello{});
  ASSERT_EQ(b.size(), kFrameHeaderBytes + 4);
  // length 4, type 1, zero, request id, little-endian.
  const uint8_t expect[] = {4, 0, 0, 0, 1, 0, 0, 0, 4, 3, 2, 1};
  EXPECT_EQ(0, std::memcmp(b.data(), expect, sizeof(expect)));
  Parsed p = parse(b);
  EXPECT_EQ(p.h.type, static_cast<uint16_t>(MessageType::kHello));
  EXPECT_EQ(p.h.request, 0x01020304u);
}

TEST(Protocol, FrameHeaderRejectsBadFields) {
  uint8_t h[kFrameHeaderBytes] = {};
  FrameHeader fh;
  auto set = [&](uint32_t len, uint16_t type, uint16_t zero) {
    std::memcpy(h, &len, 4);
    std::memcpy(h + 4, &type, 2);
    std::memcpy(h + 6, &zero, 2);
  };
  set(0, 1, 0);
  EXPECT_TRUE(parse_frame_header(h, &fh));
  set(0, 0, 0);
  EXPECT_FALSE(parse_frame_header(h, &fh)) << "type 0";
  set(0, kMaxMessageType + 1, 0);
  EXPECT_FALSE(parse_frame_header(h, &fh)) << "unknown type";
  set(0, 1, 7);
  EXPECT_FALSE(parse_frame_header(h, &fh)) << "nonzero padding";
  set(kMaxPayloadBytes, 5, 0);
  EXPECT_TRUE(parse_frame_header(h, &fh));
  set(kMaxPayloadBytes + 1, 5, 0);
  EXPECT_FALSE(parse_frame_header(h, &fh)) << "oversized";
  set(0xffffffffu, 5, 0);
  EXPECT_FALSE(parse_frame_header(h, &fh)) << "oversized";
}

TEST(Protocol, HelloAndOpenRoundTrip) {
  std::vector<uint8_t> b;
  Writer w(&b);
  HelloReply hr;
  hr.daemon_pid = 4242;
  hr.segment_name = "/voltreed-0-4242";
  hr.segment_bytes = 123456789;
  encode(w, 9, hr);
  Parsed p = parse(b);
  Reader r(p.payload.data(), p.payload.size());
  HelloReply got;
  ASSERT_TRUE(decode(r, &got));
  EXPECT_EQ(got.daemon_pid, 4242u);
  EXPECT_EQ(got.segment_name, hr.segment_name);
  EXPECT_EQ(got.segment_bytes, hr.segment_bytes);

  b.clear();
  OpenReply o;
  o.dataset = 3;
  o.fingerprint = 0xdeadbeefcafef00dull;
  o.dims = {256, 256, 108};
  o.block = {32, 32, 64};
  o.dtype = DataType::kI16;
  o.levels = 4;
  o.block_bytes = 34 * 34 * 66 * 2;
  Writer w2(&b);
  encode(w2, 1, o);
  p = parse(b);
  Reader r2(p.payload.data(), p.payload.size());
  OpenReply og;
  ASSERT_TRUE(decode(r2, &og));
  EXPECT_EQ(og.dataset, 3u);
  EXPECT_EQ(og.fingerprint, o.fingerprint);
  EXPECT_EQ(og.dims, o.dims);
  EXPECT_EQ(og.block, o.block);
  EXPECT_EQ(og.dtype, DataType::kI16);
  EXPECT_EQ(og.levels, 4u);
  EXPECT_EQ(og.block_bytes, o.block_bytes);

  // A bad dtype byte is malformed.
  p.payload[4 + 8 + 48] = 9;
  Reader r3(p.payload.data(), p.payload.size());
  EXPECT_FALSE(decode(r3, &og));
}

TEST(Protocol, AcquireChecksCountSizeAndPriorities) {
  std::vector<CutEntry> cut = {{NodeId::Make(0, 0, 0, 0).raw(), 1.0f},
                               {NodeId::Make(1, 1, 0, 0).raw(), 0.5f}};
  std::vector<uint8_t> b;
  Writer w(&b);
  encode_acquire(w, 5, 7, cut.data(), 2);
  Parsed p = parse(b);
  {
    Reader r(p.payload.data(), p.payload.size());
    uint32_t ds, n;
    const CutEntry* e;
    ASSERT_TRUE(decode_acquire(r, &ds, &e, &n));
    EXPECT_EQ(ds, 7u);
    ASSERT_EQ(n, 2u);
    CutEntry e1;
    std::memcpy(&e1, reinterpret_cast<const uint8_t*>(e) + sizeof(CutEntry), sizeof(e1));
    // By value: EXPECT_EQ binds references, and a packed member may be misaligned (UBSan).
    EXPECT_EQ(uint64_t{e1.node}, uint64_t{cut[1].node});
    EXPECT_EQ(float{e1.priority}, 0.5f);
  }
  auto decodes = [](std::vector<uint8_t> payload) {
    Reader r(payload.data(), payload.size());
    uint32_t ds, n;
    const CutEntry* e;
    return decode_acquire(r, &ds, &e, &n);
  };
  // The count says 3, two entries follow.
  std::vector<uint8_t> q = p.payload;
  q[4] = 3;
  EXPECT_FALSE(decodes(q));
  // Trailing byte.
  q = p.payload;
  q.push_back(0);
  EXPECT_FALSE(decodes(q));
  // Truncated.
  q = p.payload;
  q.pop_back();
  EXPECT_FALSE(decodes(q));
  // Over the bound (without the entries: checked before they are looked at).
  q = p.payload;
  uint32_t big = kMaxCutBlocks + 1;
  std::memcpy(q.data() + 4, &big, 4);
  EXPECT_FALSE(decodes(q));
  // A priority that is not finite.
  for (float bad : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity()}) {
    q = p.payload;
    std::memcpy(q.data() + 8 + 12 + 8, &bad, 4);
    EXPECT_FALSE(decodes(q));
  }
}

TEST(Protocol, ReadyAndVisibilityAndStats) {
  std::vector<uint8_t> b;
  Writer w(&b);
  std::vector<ReadyEntry> re = {{1, 10, 0}, {4, 0xffffffffu, 3}};
  w.begin(MessageType::kReady, 0);
  w.u32(77);
  w.u32(2);
  w.raw(re.data(), re.size() * sizeof(ReadyEntry));
  w.end();
  Parsed p = parse(b);
  Reader r(p.payload.data(), p.payload.size());
  uint32_t lease;
  std::vector<ReadyEntry> got;
  ASSERT_TRUE(decode_ready(r, &lease, &got));
  EXPECT_EQ(lease, 77u);
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[1].index, 4u);
  EXPECT_EQ(got[1].status, 3u);

  b.clear();
  std::vector<VisibilityEntry> ve = {{NodeId::Make(2, 1, 2, 3).raw(), 0.25f}};
  Writer w2(&b);
  encode_visibility(w2, 0, 1, ve.data(), 1);
  p = parse(b);
  {
    Reader rv(p.payload.data(), p.payload.size());
    uint32_t ds, n;
    const VisibilityEntry* e;
    ASSERT_TRUE(decode_visibility(rv, &ds, &e, &n));
    EXPECT_EQ(n, 1u);
  }
  float neg = -1.0f;
  std::memcpy(p.payload.data() + 8 + 8, &neg, 4);
  Reader rv2(p.payload.data(), p.payload.size());
  uint32_t ds, n;
  const VisibilityEntry* e;
  EXPECT_FALSE(decode_visibility(rv2, &ds, &e, &n)) << "negative visibility";

  std::vector<uint8_t> s;
  Writer w3(&s);
  w3.begin(MessageType::kStatsReply, 2);
  w3.u32(3);
  for (uint64_t v : {1ull, 2ull, 3ull}) w3.u64(v);
  w3.end();
  p = parse(s);
  Reader rs(p.payload.data(), p.payload.size());
  std::vector<uint64_t> vals;
  ASSERT_TRUE(decode_stats_reply(rs, &vals));
  EXPECT_EQ(vals, (std::vector<uint64_t>{1, 2, 3}));
}

// fuzz_wire's first finding: replies with zero entries memcpy'd to or from a null
// pointer (an empty vector's data(), or a null entry array), undefined behaviour that
// UBSan stops on (make test-asan runs this under it).
TEST(Protocol, EmptyRepliesAndCutsAreDecodedWithoutNullCopies) {
  std::vector<uint8_t> b;
  Writer w(&b);
  encode_acquire(w, 1, 0, nullptr, 0);
  w.begin(MessageType::kStatsReply, 2);
  w.u32(0);
  w.end();
  w.begin(MessageType::kReady, 3);
  w.u32(5);
  w.u32(0);
  w.end();
  w.begin(MessageType::kAcquireReply, 4);
  for (uint32_t v : {9u, 0u, 0u}) w.u32(v);
  w.end();
  size_t off = 0;
  std::vector<FrameHeader> headers;
  while (off < b.size()) {
    FrameHeader h;
    ASSERT_TRUE(parse_frame_header(b.data() + off, &h));
    Reader r(b.data() + off + kFrameHeaderBytes, h.length);
    switch (static_cast<MessageType>(h.type)) {
      case MessageType::kAcquire: {
        uint32_t ds, n;
        const CutEntry* e;
        EXPECT_TRUE(decode_acquire(r, &ds, &e, &n));
        EXPECT_EQ(n, 0u);
        break;
      }
      case MessageType::kStatsReply: {
        std::vector<uint64_t> v;
        EXPECT_TRUE(decode_stats_reply(r, &v));
        EXPECT_TRUE(v.empty());
        break;
      }
      case MessageType::kReady: {
        uint32_t lease;
        std::vector<ReadyEntry> v;
        EXPECT_TRUE(decode_ready(r, &lease, &v));
        EXPECT_EQ(lease, 5u);
        EXPECT_TRUE(v.empty());
        break;
      }
      case MessageType::kAcquireReply: {
        AcquireReply m;
        EXPECT_TRUE(decode(r, &m));
        EXPECT_EQ(m.lease, 9u);
        EXPECT_TRUE(m.ready.empty());
        break;
      }
      default:
        ADD_FAILURE() << "type " << h.type;
    }
    headers.push_back(h);
    off += kFrameHeaderBytes + h.length;
  }
  EXPECT_EQ(headers.size(), 4u);
}

TEST(Protocol, ErrorAndStringBounds) {
  std::vector<uint8_t> b;
  Writer w(&b);
  encode_error(w, 3, 2, std::string(5000, 'x'));  // truncated to the bound
  Parsed p = parse(b);
  Reader r(p.payload.data(), p.payload.size());
  uint32_t code;
  std::string msg;
  ASSERT_TRUE(decode_error(r, &code, &msg));
  EXPECT_EQ(code, 2u);
  EXPECT_EQ(msg.size(), kMaxMessageBytes);

  // A string length that runs past the payload.
  std::vector<uint8_t> q = {0xff, 0xff, 0, 0, 'a'};
  Reader r2(q.data(), q.size());
  std::string s;
  EXPECT_FALSE(r2.str(&s, 1 << 20));
  EXPECT_FALSE(r2.ok());
  // Over the caller's bound even though the bytes are there.
  std::vector<uint8_t> q2 = {3, 0, 0, 0, 'a', 'b', 'c'};
  Reader r3(q2.data(), q2.size());
  EXPECT_FALSE(r3.str(&s, 2));
}

// NodeGeometry must agree with Layout exactly, on every node and on ids that are not nodes.
void check_geometry(Dims3 dims, Dims3 block) {
  Layout layout(dims, block);
  NodeGeometry g(layout);
  ASSERT_EQ(g.levels(), layout.levels());
  for (int l = 0; l < layout.levels(); ++l) {
    for (NodeId n : layout.level_nodes(l)) {
      ASSERT_TRUE(g.exists(n.raw())) << n.ToString();
      Int3 p = NodeGeometry::position(n.raw());
      EXPECT_EQ(p, n.position());
      Box3 a = g.world_box(n.raw()), b = layout.world_box(n);
      ASSERT_EQ(a.lo, b.lo) << n.ToString();
      ASSERT_EQ(a.hi, b.hi) << n.ToString();
    }
    // One past the grid on each axis.
    Dims3 gr = layout.grid(l);
    EXPECT_FALSE(g.exists(NodeId::Make(l, gr.x, 0, 0).raw()));
    EXPECT_FALSE(g.exists(NodeId::Make(l, 0, gr.y, 0).raw()));
    EXPECT_FALSE(g.exists(NodeId::Make(l, 0, 0, gr.z).raw()));
  }
  EXPECT_FALSE(g.exists(NodeId::Make(layout.levels(), 0, 0, 0).raw()));
  std::mt19937_64 rng(42);
  for (int i = 0; i < 100000; ++i) {
    uint64_t raw = rng();
    if (i % 2) raw &= (uint64_t{static_cast<uint64_t>(layout.levels())} << 58) | 0x3ffffff;
    ASSERT_EQ(g.exists(raw), layout.exists(NodeId(raw))) << std::hex << raw;
  }
}

TEST(Protocol, NodeGeometryMatchesLayout) {
  check_geometry({256, 256, 108}, {32, 32, 32});
  check_geometry({181, 217, 181}, {16, 16, 16});
  check_geometry({100, 37, 9}, {8, 8, 4});
  check_geometry({5, 5, 5}, {32, 32, 32});
  check_geometry({2048, 64, 64}, {32, 32, 64});
}

TEST(Protocol, DefaultSocketPath) {
  const char* old_x = std::getenv("XDG_RUNTIME_DIR");
  const char* old_v = std::getenv("VOLTREE_SOCKET");
  std::string saved_x = old_x ? old_x : "", saved_v = old_v ? old_v : "";
  ::unsetenv("VOLTREE_SOCKET");
  ::setenv("XDG_RUNTIME_DIR", "/run/user/1234", 1);
  EXPECT_EQ(default_socket_path(), "/run/user/1234/voltree/voltreed.sock");
  ::unsetenv("XDG_RUNTIME_DIR");
  EXPECT_EQ(default_socket_path(), "/tmp/voltree-" + std::to_string(getuid()) + "/voltreed.sock");
  ::setenv("VOLTREE_SOCKET", "/x/y.sock", 1);
  EXPECT_EQ(default_socket_path(), "/x/y.sock");
  if (old_x) ::setenv("XDG_RUNTIME_DIR", saved_x.c_str(), 1);
  if (old_v) {
    ::setenv("VOLTREE_SOCKET", saved_v.c_str(), 1);
  } else {
    ::unsetenv("VOLTREE_SOCKET");
  }
}

}  // namespace
}  // namespace voltree::client::wire
