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

#include "client/protocol.h"
#include "storage/status.h"

namespace voltree::daemon {

class Segment {
 public:
  struct Options {
    uint32_t slot_count = 0;
    uint64_t slot_bytes = 0;   // largest block; the stride rounds it up to kSlotAlignment
    bool group_readable = false;
    gid_t group = static_cast<gid_t>(-1);  // chown to this group when group_readable
    bool prefault = true;
  };

  // Bytes a segment with these options maps.
  static uint64_t bytes_for(const Options& o);
  // Slots that fit in `bytes` (for --mem).
  static uint32_t slots_for(uint64_t bytes, uint64_t slot_bytes);

  // Creates the object `name` ("/voltreed-..."). Errors: ResourceExhausted (not enough room
  // in /dev/shm), IoError (exists, permissions, mapping).
  static Result<std::unique_ptr<Segment>> Create(const std::string& name, const Options& o);
  ~Segment();  // unmaps and unlinks
  Segment(const Segment&) = delete;
  Segment& operator=(const Segment&) = delete;

  const std::string& name() const { return name_; }
  uint64_t bytes() const { return bytes_; }
  uint32_t slot_count() const { return header()->slot_count; }
  uint64_t slot_stride() const { return header()->slot_stride; }
  const client::wire::SegmentHeader* header() const {
    return reinterpret_cast<const client::wire::SegmentHeader*>(base_);
  }
  uint8_t* slot(uint32_t i) const {
    return base_ + header()->slots_offset + uint64_t{i} * header()->slot_stride;
  }
  client::wire::SlotInfo* slot_info(uint32_t i) const {
    return reinterpret_cast<client::wire::SlotInfo*>(base_ + header()->slot_info_offset) + i;
  }
  // The slot's generation (protocol.h, SlotInfo): begin_fill makes it odd before the slot
  // is written for another block, end_fill even once its SlotInfo names the new contents
  // (or no block, after a failed rebuild). Server thread only; clients read it.
  void begin_fill(uint32_t i) const;
  void end_fill(uint32_t i) const;
  // Publishes the lease capacity and the connection share (SegmentHeader's live fields).
  void set_capacity(uint32_t lease_capacity, uint32_t connection_share) const;
  // Seconds the pre-fault took (logged).
  double prefault_seconds() const { return prefault_seconds_; }

 private:
  Segment() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
  std::string name_;
  uint8_t* base_ = nullptr;
  uint64_t bytes_ = 0;
  double prefault_seconds_ = 0;
};

// Removes the segments "/voltreed-<uid>-<pid>" of daemons of this uid that no longer run
// (a daemon killed with -9 leaves its segment behind). Returns how many it removed.
int remove_stale_segments(uid_t uid);

}  // namespace voltree::daemon
