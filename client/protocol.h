// The voltreed wire protocol and shared-segment layout: the one header that the daemon and
// the client library share. Everything here crosses a process boundary; layouts and
// numbers are stored on the wire or in the segment: do not change them, only append, and
// bump kProtocolVersion / kSegmentLayoutVersion when a layout changes.
//
// Transport: a Unix stream socket. Every message is one frame:
//
//   byte 0        4        6        8            12                12+length
//        +--------+--------+--------+------------+--------------------+
//        | length | type   | zero   | request id |  payload (length)  |
//        +--------+--------+--------+------------+--------------------+
//   length: payload bytes, u32 little-endian, <= kMaxPayloadBytes (checked before any
//           allocation, so a connection's input buffer never exceeds header + that bound)
//   type:   MessageType (u16); zero: must be 0; request id: echoed in the reply (0 for
//           notifications)
//
// Payload fields are little-endian and packed, in the order the structs below list them;
// a count is followed by exactly that many entries and the payload must end there. The
// daemon closes a connection that sends anything else (bad length, unknown type, trailing
// bytes, ids outside the dataset, counts over a bound): a broken or hostile client can
// only hurt itself. Requests that are well formed but cannot be served get an kError
// reply and the connection stays open.
//
// Conversation: the client's first frame must be kHello; the daemon answers kHelloReply
// (protocol version, segment name) or kError + close on a version mismatch. Then, in any
// order: kOpen -> kOpenReply; kAcquire -> kAcquireReply (the resident blocks at once),
// then kReady notifications for the rest as they are rebuilt; kRelease (no reply);
// kPublishVisibility (no reply); kStats -> kStatsReply.
//
// The segment: one POSIX shared-memory object created by the daemon (mode 0600, 0640 with
// --group), mapped read-only by clients:
//
//   offset 0                    slot_info_offset            slots_offset
//   +---------------------------+---------------------------+--------------------------+
//   | SegmentHeader (4096 B)    | SlotInfo[slot_count]      | chunk 0 | chunk 1 | ...    |
//   +---------------------------+---------------------------+--------------------------+
//   Slot size classes (layout 3): the slots are carved out of chunk_count chunks of
//   chunk_bytes; each chunk holds the slots of one class (one per distinct block size,
//   SlotClassInfo: its stride and how many slots a chunk holds) and changes class on
//   demand. Slot i belongs to chunk i / slots_per_chunk_max. A slot's bytes are found from
//   its SlotInfo: offset (from the segment's start) and bytes, read under the generation
//   (seqlock) like the rest of SlotInfo; a block is Reconstructor::block_bytes() of its
//   dataset with the apron.
//
// A slot named in kAcquireReply / kReady is pinned for that lease: the daemon does not
// touch the slot or its SlotInfo until the lease is released or the connection closes.
#pragma once

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <string>
#include <string_view>
#include <type_traits>
#include <unistd.h>
#include <vector>

#include "storage/layout.h"
#include "storage/node_id.h"
#include "storage/types.h"

namespace voltree::client::wire {

inline constexpr uint32_t kProtocolVersion = 1;

// Bounds. The daemon checks each before it allocates or loops.
inline constexpr uint32_t kFrameHeaderBytes = 12;
inline constexpr uint32_t kMaxPayloadBytes = 1u << 20;      // one frame's payload
inline constexpr uint32_t kMaxCutBlocks = 65536;            // entries in one acquire/publish
inline constexpr uint32_t kMaxPathBytes = 4096;             // store path in kOpen
inline constexpr uint32_t kMaxMessageBytes = 1024;          // kError text
inline constexpr uint32_t kMaxLeasesPerConnection = 256;
inline constexpr uint32_t kMaxPinsPerConnection = 1u << 18;
inline constexpr uint32_t kMaxConnections = 256;
inline constexpr size_t kMaxOutputBytes = 8u << 20;         // daemon stops reading above this

// Message types. Stored on the wire: do not renumber.
enum class MessageType : uint16_t {
  kHello = 1,
  kHelloReply = 2,
  kOpen = 3,
  kOpenReply = 4,
  kAcquire = 5,
  kAcquireReply = 6,
  kReady = 7,
  kRelease = 8,
  kPublishVisibility = 9,
  kStats = 10,
  kStatsReply = 11,
  kError = 12,
};
inline constexpr uint16_t kMaxMessageType = 12;

// The daemon's counters in kStatsReply, in this order. Append only.
inline constexpr const char* kStatNames[] = {
    "resident_blocks",  // RAM slots holding a ready block
    "pinned_blocks",    // of which pinned by some lease or an in-flight job
    "ram_hits",         // acquired blocks that were resident
    "disk_hits",        // acquired blocks loaded back from the disk tier
    "misses",           // acquired blocks rebuilt from the store
    "evictions",        // blocks evicted from RAM
    "spilled_blocks",   // blocks written to the disk tier
    "clients",          // open connections past hello
    "slots",            // RAM slots in the segment
    "free_slots",       // RAM slots never used or freed
    "disk_blocks",      // valid blocks in the disk tier
    "disk_slots",       // capacity of the disk tier in blocks
    "disk_evictions",   // blocks dropped from the disk tier to make room
    "disk_corrupt",     // disk blocks that failed their checksum (dropped and rebuilt)
    "disk_errors",      // disk I/O errors (spilling stops after the first write error)
    "spilling",         // 1 while the disk tier accepts writes
    "coalesced",        // acquired blocks that joined a rebuild already queued
    "queued_jobs",      // rebuilds waiting for a worker
    "running_jobs",     // rebuilds on a worker now
    "reconstructed_blocks",  // blocks rebuilt by the workers (clients' and internal)
    "reconstruct_bytes",     // their bytes
    "reconstruct_ns",        // worker CPU time spent rebuilding them
    "prefetched_blocks",     // blocks rebuilt for the visibility board's prefetch
    "cancelled_jobs",        // queued rebuilds nobody wanted any more
    "failed_blocks",         // rebuilds that failed (store error): reported to clients
    "refused_connections",   // peers refused by the credentials check or the bound
    "protocol_errors",       // connections closed for a malformed message
    "leases",                // open leases over all connections
    "datasets",              // stores served
    "uptime_seconds",
    "visibility_updates",    // visibility messages accepted (viewers publishing their view)
    "waiting_requests",      // acquires admitted later: waiting for slots (FIFO), now
    "waiting_blocks",        // the blocks of those requests
    "lease_blocks",          // distinct blocks held by admitted leases (pinned or being built)
    "lease_capacity",        // the most lease_blocks may reach: slots less the rebuild reserve
    "connection_share",      // a connection's fair share of lease_capacity now
    "waited_requests",       // acquires that had to wait, since start
    // Slot size classes (daemon/README.md, "Slot size classes"). lease_capacity,
    // connection_share, slots and free_slots above count in slots of the largest class.
    "lease_bytes",             // bytes of the distinct blocks held by admitted leases
    "lease_capacity_bytes",    // the most lease_bytes may reach
    "connection_share_bytes",  // a connection's fair share of it now
    "slot_classes",            // slot size classes (one per distinct block size)
    // per class, up to kMaxSlotClasses: the stride of its slots (block bytes rounded up),
    // its slots now (its chunks x slots a chunk), and those holding or filling a block
    "class0_block_bytes", "class0_slots", "class0_used",
    "class1_block_bytes", "class1_slots", "class1_used",
    "class2_block_bytes", "class2_slots", "class2_used",
    "class3_block_bytes", "class3_slots", "class3_used",
    "class4_block_bytes", "class4_slots", "class4_used",
    "class5_block_bytes", "class5_slots", "class5_used",
    "class6_block_bytes", "class6_slots", "class6_used",
    "class7_block_bytes", "class7_slots", "class7_used",
};
inline constexpr size_t kStatCount = sizeof(kStatNames) / sizeof(kStatNames[0]);

// ---- The segment -----------------------------------------------------------------

inline constexpr char kSegmentMagic[16] = "voltreed-segmnt";  // 15 chars + NUL
// 2: SlotInfo generation, header shares; 3: slot size classes (chunks), SlotInfo offset.
inline constexpr uint32_t kSegmentLayoutVersion = 3;
inline constexpr uint32_t kMaxSlotClasses = 8;
inline constexpr uint64_t kSegmentHeaderBytes = 4096;
inline constexpr uint64_t kSlotAlignment = 64;

struct SegmentHeader {
  char magic[16];
  uint32_t layout_version;
  uint32_t header_bytes;       // kSegmentHeaderBytes
  uint64_t segment_bytes;      // whole mapping
  uint64_t slot_info_offset;   // SlotInfo[slot_count]
  uint64_t slots_offset;       // slot 0
  uint64_t slot_stride;        // bytes between slots (multiple of kSlotAlignment)
  uint32_t slot_count;
  uint32_t daemon_pid;
  uint64_t created_unix_ns;
  // Live (the daemon updates them; read with an atomic load, segment_view.h): the distinct
  // blocks all admitted leases together may hold, the ancestors their rebuilds pin
  // included (the slots less a reserve for rebuilds in flight: the most one acquire may
  // need), and one connection's fair share of them now. A client that cuts a large cut into
  // batches takes SegmentView::batch_blocks() (daemon/README.md, "Capacity").
  // Both count in slots of the largest class; the _bytes fields below are exact.
  uint32_t lease_capacity;
  uint32_t connection_share;
  // Layout 3: slot size classes. slot_stride above is the largest class's stride;
  // slots_offset is chunk 0; slot_count = chunk_count * slots_per_chunk_max.
  uint64_t chunk_bytes;
  uint32_t chunk_count;
  uint32_t slots_per_chunk_max;  // of the smallest class
  uint32_t class_count;          // <= kMaxSlotClasses
  uint32_t reserved0;
  uint64_t lease_capacity_bytes;    // live: what all admitted leases may hold, in bytes
  uint64_t connection_share_bytes;  // live: one connection's share, in bytes
  struct SlotClassInfo {
    uint64_t stride;      // bytes a slot of this class takes (multiple of kSlotAlignment)
    uint32_t per_chunk;   // slots a chunk of this class holds
    uint32_t reserved;
  } classes[kMaxSlotClasses];
};
static_assert(std::is_trivially_copyable_v<SegmentHeader> && sizeof(SegmentHeader) == 248);
static_assert(offsetof(SegmentHeader, lease_capacity) == 72 &&
              offsetof(SegmentHeader, connection_share) == 76 &&
              offsetof(SegmentHeader, lease_capacity_bytes) == 104 &&
              offsetof(SegmentHeader, classes) == 120);

// A block's cost in the capacity contract (daemon/README.md, "Slot size classes"): the
// bytes of the chunk its slot takes, chunk_bytes / per_chunk of its class (the largest
// class: one chunk). The daemon counts leases in it; a client sizes its batches with it.
inline uint64_t slot_cost(const SegmentHeader& h, uint32_t cls) {
  return h.chunk_bytes / std::max<uint32_t>(h.classes[cls].per_chunk, 1);
}
// The class a block of `block_bytes` is kept in: the smallest stride that holds it;
// class_count when none does.
inline uint32_t slot_class_for(const SegmentHeader& h, uint64_t block_bytes) {
  uint32_t best = h.class_count;
  for (uint32_t k = 0; k < std::min(h.class_count, kMaxSlotClasses); ++k) {
    if (h.classes[k].stride >= block_bytes &&
        (best == h.class_count || h.classes[k].stride < h.classes[best].stride)) {
      best = k;
    }
  }
  return best;
}

// What a slot holds, written by the daemon before it names the slot to a client.
//   bits: node = NodeId::raw(); dataset = kOpenReply's id; bytes = voxel bytes held;
//   generation: a seqlock. The daemon makes it odd before the slot is (re)filled and even
//   again once node, dataset and bytes describe the new contents, so every reuse of a
//   slot changes it. A client records it when it is handed the slot and compares it
//   before and after it reads the voxels (BlockView::check): a change means the slot was
//   reused under it (its lease is gone), and the bytes it read must not be used.
//   offset: where the slot's bytes start, from the segment's start (layout 3: a slot moves
//   when its chunk changes class, and the generation changes with it).
struct SlotInfo {
  uint64_t node;
  uint32_t dataset;
  uint32_t bytes;
  uint64_t generation;  // atomic: __atomic_load_n / __atomic_store_n, never a plain access
  uint64_t offset;
};
static_assert(std::is_trivially_copyable_v<SlotInfo> && sizeof(SlotInfo) == 32);

inline constexpr uint32_t kNoDataset = 0xffffffffu;

// "/voltreed-<uid>-<pid>": unique per daemon; stale ones are removed at start-up.
inline std::string segment_name(uid_t uid, pid_t pid) {
  return "/voltreed-" + std::to_string(uid) + "-" + std::to_string(pid);
}

// $VOLTREE_SOCKET if set, else $XDG_RUNTIME_DIR/voltree/voltreed.sock, else
// /tmp/voltree-$UID/voltreed.sock. kDefaultSocketHelp says so in every --socket's help.
inline constexpr const char* kDefaultSocketHelp =
    "$VOLTREE_SOCKET, else $XDG_RUNTIME_DIR/voltree/voltreed.sock, else /tmp/voltree-$UID/voltreed.sock";
inline std::string default_socket_path() {
  if (const char* s = std::getenv("VOLTREE_SOCKET"); s && *s) return s;
  if (const char* x = std::getenv("XDG_RUNTIME_DIR"); x && *x) {
    return std::string(x) + "/voltree/voltreed.sock";
  }
  return "/tmp/voltree-" + std::to_string(getuid()) + "/voltreed.sock";
}

// ---- Node ids on the wire ----------------------------------------------------------

// Checks and places node ids of one dataset in a few nanoseconds (the daemon checks every
// id of every cut; the client builds a view per block). Same answers as Layout::exists and
// Layout::world_box, computed with branch-free Morton decoding.
class NodeGeometry {
 public:
  NodeGeometry() = default;
  explicit NodeGeometry(const Layout& layout) : dims_(layout.dims()), block_(layout.block()) {
    levels_ = layout.levels();
    for (int l = 0; l < levels_ && l < NodeId::kMaxLevels; ++l) {
      grid_[l] = layout.grid(l);
      scale_[l] = layout.scale(l);
    }
  }

  int levels() const { return levels_; }

  static Int3 position(uint64_t raw) { return NodeId(raw & ((1ull << 57) - 1)).position(); }

  bool exists(uint64_t raw) const {
    int l = static_cast<int>(raw >> 58);
    if (l >= levels_ || (raw & (1ull << 57))) return false;
    Int3 p = position(raw);
    const Dims3& g = grid_[l];
    return p.x < g.x && p.y < g.y && p.z < g.z;
  }

  // REQUIRES: exists(raw).
  Box3 world_box(uint64_t raw) const {
    int l = static_cast<int>(raw >> 58);
    Int3 p = position(raw);
    int64_t s = scale_[l];
    Box3 w;
    for (int a = 0; a < 3; ++a) {
      int64_t lo = p[a] * block_[a];
      w.lo[a] = std::min(lo * s, dims_[a]);
      w.hi[a] = std::min((lo + block_[a]) * s, dims_[a]);
    }
    return w;
  }

 private:
  Dims3 dims_, block_;
  int levels_ = 0;
  Dims3 grid_[NodeId::kMaxLevels];
  int64_t scale_[NodeId::kMaxLevels] = {};
};

// ---- Codec -------------------------------------------------------------------------

// Appends frames to a byte buffer. Little-endian hosts only (checked at compile time).
static_assert(std::endian::native == std::endian::little, "voltree's wire format is little-endian");

class Writer {
 public:
  explicit Writer(std::vector<uint8_t>* out) : out_(out) {}
  // Starts a frame; end() fills in its length.
  void begin(MessageType type, uint32_t request) {
    start_ = out_->size();
    u32(0);
    u16(static_cast<uint16_t>(type));
    u16(0);
    u32(request);
  }
  void end() {
    uint32_t len = static_cast<uint32_t>(out_->size() - start_ - kFrameHeaderBytes);
    std::memcpy(out_->data() + start_, &len, 4);
  }
  void u8(uint8_t v) { out_->push_back(v); }
  void u16(uint16_t v) { raw(&v, 2); }
  void u32(uint32_t v) { raw(&v, 4); }
  void u64(uint64_t v) { raw(&v, 8); }
  void f32(float v) { raw(&v, 4); }
  void i64(int64_t v) { raw(&v, 8); }
  void str(std::string_view s) {
    u32(static_cast<uint32_t>(s.size()));
    raw(s.data(), s.size());
  }
  void raw(const void* p, size_t n) {
    size_t at = out_->size();
    out_->resize(at + n);
    if (n) std::memcpy(out_->data() + at, p, n);  // p may be null when n is 0
  }
  // Reserves n bytes and returns where they start (for bulk entries).
  uint8_t* grow(size_t n) {
    size_t at = out_->size();
    out_->resize(at + n);
    return out_->data() + at;
  }

 private:
  std::vector<uint8_t>* out_;
  size_t start_ = 0;
};

// Reads a payload; every get fails (returns false, and stays failed) past the end.
class Reader {
 public:
  Reader(const uint8_t* p, size_t n) : p_(p), end_(p + n) {}
  bool u8(uint8_t* v) { return raw(v, 1); }
  bool u16(uint16_t* v) { return raw(v, 2); }
  bool u32(uint32_t* v) { return raw(v, 4); }
  bool u64(uint64_t* v) { return raw(v, 8); }
  bool i64(int64_t* v) { return raw(v, 8); }
  bool f32(float* v) { return raw(v, 4); }
  bool str(std::string* s, uint32_t max_bytes) {
    uint32_t n;
    if (!u32(&n) || n > max_bytes || static_cast<size_t>(end_ - p_) < n) return fail();
    s->assign(reinterpret_cast<const char*>(p_), n);
    p_ += n;
    return true;
  }
  bool raw(void* v, size_t n) {
    if (!ok_ || static_cast<size_t>(end_ - p_) < n) return fail();
    std::memcpy(v, p_, n);
    p_ += n;
    return true;
  }
  // Exactly `count` entries of `entry_bytes` must remain: returns them, or nullptr.
  const uint8_t* entries(uint32_t count, size_t entry_bytes) {
    if (!ok_ || static_cast<size_t>(end_ - p_) != static_cast<size_t>(count) * entry_bytes) {
      fail();
      return nullptr;
    }
    const uint8_t* at = p_;
    p_ = end_;
    return at;
  }
  bool ok() const { return ok_; }
  // True when everything was read and nothing is left over.
  bool done() const { return ok_ && p_ == end_; }

 private:
  bool fail() {
    ok_ = false;
    return false;
  }
  const uint8_t* p_;
  const uint8_t* end_;
  bool ok_ = true;
};

struct FrameHeader {
  uint32_t length = 0;
  uint16_t type = 0;
  uint16_t zero = 0;
  uint32_t request = 0;
};

// Parses a frame header. False when malformed (bad type, nonzero pad, too long).
inline bool parse_frame_header(const uint8_t* p, FrameHeader* h) {
  std::memcpy(&h->length, p, 4);
  std::memcpy(&h->type, p + 4, 2);
  std::memcpy(&h->zero, p + 6, 2);
  std::memcpy(&h->request, p + 8, 4);
  return h->zero == 0 && h->type >= 1 && h->type <= kMaxMessageType &&
         h->length <= kMaxPayloadBytes;
}

// ---- Messages ----------------------------------------------------------------------
// One struct per payload; encode_* appends a whole frame, decode_* parses a payload
// (false: malformed). Entry structs are the packed wire layout (memcpy'd in bulk).

struct Hello {
  uint32_t version = kProtocolVersion;
};
inline void encode(Writer& w, uint32_t req, const Hello& m) {
  w.begin(MessageType::kHello, req);
  w.u32(m.version);
  w.end();
}
inline bool decode(Reader& r, Hello* m) { return r.u32(&m->version) && r.done(); }

struct HelloReply {
  uint32_t version = kProtocolVersion;
  uint32_t daemon_pid = 0;
  std::string segment_name;
  uint64_t segment_bytes = 0;
};
inline void encode(Writer& w, uint32_t req, const HelloReply& m) {
  w.begin(MessageType::kHelloReply, req);
  w.u32(m.version);
  w.u32(m.daemon_pid);
  w.str(m.segment_name);
  w.u64(m.segment_bytes);
  w.end();
}
inline bool decode(Reader& r, HelloReply* m) {
  return r.u32(&m->version) && r.u32(&m->daemon_pid) && r.str(&m->segment_name, 255) &&
         r.u64(&m->segment_bytes) && r.done();
}

struct Open {
  std::string path;
};
inline void encode(Writer& w, uint32_t req, const Open& m) {
  w.begin(MessageType::kOpen, req);
  w.str(m.path);
  w.end();
}
inline bool decode(Reader& r, Open* m) { return r.str(&m->path, kMaxPathBytes) && r.done(); }

struct OpenReply {
  uint32_t dataset = 0;
  uint64_t fingerprint = 0;  // identifies the store's content (daemon/catalogue.h)
  Dims3 dims, block;
  DataType dtype = DataType::kU8;
  uint32_t levels = 0;
  uint32_t block_bytes = 0;  // voxels with apron, bytes
};
inline void encode(Writer& w, uint32_t req, const OpenReply& m) {
  w.begin(MessageType::kOpenReply, req);
  w.u32(m.dataset);
  w.u64(m.fingerprint);
  for (int a = 0; a < 3; ++a) w.i64(m.dims[a]);
  for (int a = 0; a < 3; ++a) w.i64(m.block[a]);
  w.u8(static_cast<uint8_t>(m.dtype));
  w.u32(m.levels);
  w.u32(m.block_bytes);
  w.end();
}
inline bool decode(Reader& r, OpenReply* m) {
  uint8_t t = 0;
  bool ok = r.u32(&m->dataset) && r.u64(&m->fingerprint);
  for (int a = 0; a < 3; ++a) ok = ok && r.i64(&m->dims[a]);
  for (int a = 0; a < 3; ++a) ok = ok && r.i64(&m->block[a]);
  ok = ok && r.u8(&t) && r.u32(&m->levels) && r.u32(&m->block_bytes) && r.done();
  if (!ok || !dtype_known(t) || m->levels < 1 || m->levels > NodeId::kMaxLevels) return false;
  m->dtype = static_cast<DataType>(t);
  return true;
}

#pragma pack(push, 1)
struct CutEntry {  // 12 bytes
  uint64_t node;
  float priority;  // higher is more important; finite
};
struct SlotRef {  // 8 bytes
  uint32_t index;  // position in the acquire's cut
  uint32_t slot;
};
struct ReadyEntry {  // 12 bytes
  uint32_t index;
  uint32_t slot;    // valid when status == 0
  uint32_t status;  // Status::Code; nonzero: the block could not be rebuilt
};
struct VisibilityEntry {  // 12 bytes
  uint64_t node;
  float value;  // finite, >= 0
};
#pragma pack(pop)
static_assert(sizeof(CutEntry) == 12 && sizeof(SlotRef) == 8 && sizeof(ReadyEntry) == 12 &&
              sizeof(VisibilityEntry) == 12);

// kAcquire: u32 dataset, u32 count, count x CutEntry.
inline void encode_acquire(Writer& w, uint32_t req, uint32_t dataset, const CutEntry* e,
                           uint32_t count) {
  w.begin(MessageType::kAcquire, req);
  w.u32(dataset);
  w.u32(count);
  w.raw(e, sizeof(CutEntry) * count);
  w.end();
}
// Points *entries into the payload (valid while the payload is). Checks the count bound and
// that every priority is finite; ids are the caller's to check (NodeGeometry).
inline bool decode_acquire(Reader& r, uint32_t* dataset, const CutEntry** entries,
                           uint32_t* count) {
  if (!r.u32(dataset) || !r.u32(count) || *count > kMaxCutBlocks) return false;
  const uint8_t* p = r.entries(*count, sizeof(CutEntry));
  if (!p) return false;
  *entries = reinterpret_cast<const CutEntry*>(p);
  for (uint32_t i = 0; i < *count; ++i) {
    float pr;
    std::memcpy(&pr, p + i * sizeof(CutEntry) + 8, 4);
    if (!std::isfinite(pr)) return false;
  }
  return true;
}

// kAcquireReply: u32 lease, u32 pending, u32 count, count x SlotRef.
struct AcquireReply {
  uint32_t lease = 0;
  uint32_t pending = 0;
  std::vector<SlotRef> ready;
};
inline bool decode(Reader& r, AcquireReply* m) {
  uint32_t n;
  if (!r.u32(&m->lease) || !r.u32(&m->pending) || !r.u32(&n) || n > kMaxCutBlocks) return false;
  const uint8_t* p = r.entries(n, sizeof(SlotRef));
  if (!p) return false;
  m->ready.resize(n);
  if (n) std::memcpy(m->ready.data(), p, n * sizeof(SlotRef));  // data() is null when empty
  return true;
}

// kReady: u32 lease, u32 count, count x ReadyEntry.
inline bool decode_ready(Reader& r, uint32_t* lease, std::vector<ReadyEntry>* out) {
  uint32_t n;
  if (!r.u32(lease) || !r.u32(&n) || n > kMaxCutBlocks) return false;
  const uint8_t* p = r.entries(n, sizeof(ReadyEntry));
  if (!p) return false;
  size_t at = out->size();
  out->resize(at + n);
  if (n) std::memcpy(out->data() + at, p, n * sizeof(ReadyEntry));
  return true;
}

// kRelease: u32 lease.
inline void encode_release(Writer& w, uint32_t req, uint32_t lease) {
  w.begin(MessageType::kRelease, req);
  w.u32(lease);
  w.end();
}
inline bool decode_release(Reader& r, uint32_t* lease) { return r.u32(lease) && r.done(); }

// kPublishVisibility: u32 dataset, u32 count, count x VisibilityEntry.
inline void encode_visibility(Writer& w, uint32_t req, uint32_t dataset,
                              const VisibilityEntry* e, uint32_t count) {
  w.begin(MessageType::kPublishVisibility, req);
  w.u32(dataset);
  w.u32(count);
  w.raw(e, sizeof(VisibilityEntry) * count);
  w.end();
}
inline bool decode_visibility(Reader& r, uint32_t* dataset, const VisibilityEntry** entries,
                              uint32_t* count) {
  if (!r.u32(dataset) || !r.u32(count) || *count > kMaxCutBlocks) return false;
  const uint8_t* p = r.entries(*count, sizeof(VisibilityEntry));
  if (!p) return false;
  *entries = reinterpret_cast<const VisibilityEntry*>(p);
  for (uint32_t i = 0; i < *count; ++i) {
    float v;
    std::memcpy(&v, p + i * sizeof(VisibilityEntry) + 8, 4);
    if (!std::isfinite(v) || v < 0) return false;
  }
  return true;
}

// kStats: empty. kStatsReply: u32 count, count x u64 (kStatNames order; a newer daemon may
// send more, which an older client ignores).
inline void encode_stats_request(Writer& w, uint32_t req) {
  w.begin(MessageType::kStats, req);
  w.end();
}
inline bool decode_stats_reply(Reader& r, std::vector<uint64_t>* values) {
  uint32_t n;
  if (!r.u32(&n) || n > 4096) return false;
  const uint8_t* p = r.entries(n, 8);
  if (!p) return false;
  values->resize(n);
  if (n) std::memcpy(values->data(), p, n * 8);  // fuzz_wire: memcpy from/to null is UB
  return true;
}

// kError: u32 Status::Code, string message.
inline void encode_error(Writer& w, uint32_t req, uint32_t code, std::string_view message) {
  w.begin(MessageType::kError, req);
  w.u32(code);
  w.str(message.substr(0, kMaxMessageBytes));
  w.end();
}
inline bool decode_error(Reader& r, uint32_t* code, std::string* message) {
  return r.u32(code) && r.str(message, kMaxMessageBytes) && r.done();
}

}  // namespace voltree::client::wire
