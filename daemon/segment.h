// Segment: the daemon's side of the shared-memory block cache (layout in client/protocol.h).
// One POSIX shared-memory object (Boost.Interprocess), created exclusively, mode 0600 (0640
// and chowned to the group with --group), pre-faulted — populated, then every page written
// once from user space (segment.cc: under shadow paging the populate alone leaves a trap on
// each page's first write) — so that the first rebuild into a slot pays no page costs,
// unlinked when the Segment is destroyed (clean shutdown).
//
// Only the daemon writes: the worker that fills a slot owns it while it is kFilling; the
// server thread writes SlotInfo before it names the slot to a client. Thread-safety: the
// pointers may be used from any thread under that ownership rule.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <sys/types.h>
#include <vector>

#include "client/protocol.h"
#include "storage/status.h"

namespace voltree::daemon {

// The slot size classes of a segment (daemon/README.md, "Slot size classes"): one class per
// distinct block size (the stride: the size rounded up to kSlotAlignment; at most
// kMaxSlotClasses, the closest sizes merged upwards), all carved out of chunks of one size,
// chunk_bytes, chosen so that every class fills a chunk with little waste. A chunk holds
// the slots of one class at a time and changes class on demand (slot_table.h).
struct SlotPlan {
  uint64_t chunk_bytes = 0;
  std::vector<uint64_t> strides;     // ascending
  std::vector<uint32_t> per_chunk;   // slots a chunk of each class holds

  // The plan for blocks of these sizes (any order, duplicates allowed; none zero).
  static SlotPlan For(const std::vector<uint64_t>& block_bytes);
  uint32_t classes() const { return static_cast<uint32_t>(strides.size()); }
  // Slot ids a chunk owns: those of the smallest class (the most per chunk).
  uint32_t ids_per_chunk() const { return per_chunk.empty() ? 0 : per_chunk.front(); }
  // The smallest class that holds a block of `bytes`; classes() when none does.
  uint32_t class_for(uint64_t bytes) const;
  // A block's cost in the capacity contract: its share of a chunk, chunk_bytes / per_chunk
  // (kept: the server counts it per block of every acquire).
  std::vector<uint64_t> costs;
  uint64_t cost(uint32_t cls) const { return costs[cls]; }
};

class Segment {
 public:
  struct Options {
    SlotPlan plan;            // empty: one class of slot_bytes
    uint32_t chunk_count = 0; // with a plan
    // One class (tests): slot_count chunks of one slot of slot_bytes.
    uint32_t slot_count = 0;
    uint64_t slot_bytes = 0;
    bool group_readable = false;
    gid_t group = static_cast<gid_t>(-1);  // chown to this group when group_readable
    bool prefault = true;
  };

  // Bytes a segment with these options maps.
  static uint64_t bytes_for(const Options& o);
  // Chunks that fit in `bytes` (for --mem).
  static uint32_t chunks_for(uint64_t bytes, const SlotPlan& plan);
  // Slots of one class of slot_bytes that fit in `bytes`.
  static uint32_t slots_for(uint64_t bytes, uint64_t slot_bytes) {
    return chunks_for(bytes, SlotPlan::For({slot_bytes}));
  }

  // Creates the object `name` ("/voltreed-..."). Errors: ResourceExhausted (not enough room
  // in /dev/shm), IoError (exists, permissions, mapping).
  static Result<std::unique_ptr<Segment>> Create(const std::string& name, const Options& o);
  ~Segment();  // unmaps and unlinks
  Segment(const Segment&) = delete;
  Segment& operator=(const Segment&) = delete;

  const std::string& name() const { return name_; }
  uint64_t bytes() const { return bytes_; }
  const SlotPlan& plan() const { return plan_; }
  uint32_t chunk_count() const { return header()->chunk_count; }
  // Slot ids (SlotInfo entries): chunk_count * plan().ids_per_chunk().
  uint32_t slot_count() const { return header()->slot_count; }
  // The largest class's stride.
  uint64_t slot_stride() const { return header()->slot_stride; }
  const client::wire::SegmentHeader* header() const {
    return reinterpret_cast<const client::wire::SegmentHeader*>(base_);
  }
  // Where slot `j` of chunk `chunk` starts in a chunk of class `cls` (bytes from the start).
  uint64_t offset_of(uint32_t chunk, uint32_t j, uint32_t cls) const {
    return header()->slots_offset + uint64_t{chunk} * plan_.chunk_bytes + uint64_t{j} * plan_.strides[cls];
  }
  uint8_t* at(uint64_t offset) const { return base_ + offset; }
  // Slot i's bytes where its SlotInfo says (tests; the daemon goes by its slot table).
  uint8_t* slot(uint32_t i) const { return at(slot_info(i)->offset); }
  client::wire::SlotInfo* slot_info(uint32_t i) const {
    return reinterpret_cast<client::wire::SlotInfo*>(base_ + header()->slot_info_offset) + i;
  }
  // The slot's generation (protocol.h, SlotInfo): begin_fill makes it odd before the slot
  // is written for another block, end_fill even once its SlotInfo names the new contents
  // (or no block, after a failed rebuild). Server thread only; clients read it.
  void begin_fill(uint32_t i) const;
  void end_fill(uint32_t i) const;
  // Publishes the lease capacity and the connection share (SegmentHeader's live fields),
  // in bytes; the u32 fields get them in slots of the largest class.
  void set_capacity(uint64_t lease_capacity_bytes, uint64_t connection_share_bytes) const;
  // Seconds the pre-fault took (logged).
  double prefault_seconds() const { return prefault_seconds_; }

 private:
  Segment() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
  std::string name_;
  uint8_t* base_ = nullptr;
  uint64_t bytes_ = 0;
  SlotPlan plan_;
  double prefault_seconds_ = 0;
};

// Removes the segments "/voltreed-<uid>-<pid>" of daemons of this uid that no longer run
// (a daemon killed with -9 leaves its segment behind). Returns how many it removed.
int remove_stale_segments(uid_t uid);

}  // namespace voltree::daemon
