// SegmentView: a client's read-only attachment to the daemon's segment (layout in
// protocol.h). It maps the shared-memory object PROT_READ, checks the header's magic,
// layout version and sizes, and turns slot numbers into pointers. A client can read the
// segment but never write it.
//
// Lifetime: pointers are valid while the view lives. A slot's bytes are stable only while
// a lease of this client pins it (the daemon reuses unpinned slots).
// Thread-safety: immutable after Attach; any thread.
#pragma once

#include <sys/types.h>

#include <algorithm>
#include <cstdint>
#include <memory>
#include <string>

#include "client/protocol.h"
#include "storage/status.h"

namespace voltree::client {

class SegmentView {
 public:
  // Errors: NotFound (no such segment), Corruption (bad magic/version/sizes), IoError
  // (also: the segment does not belong to `owner`, the daemon's uid, when one is given;
  // another user could have created a segment of that name first).
  static Result<std::unique_ptr<SegmentView>> Attach(const std::string& name,
                                                     uint64_t expected_bytes,
                                                     uid_t owner = static_cast<uid_t>(-1));
  ~SegmentView();
  SegmentView(const SegmentView&) = delete;
  SegmentView& operator=(const SegmentView&) = delete;

  const wire::SegmentHeader& header() const { return header_; }
  uint32_t slot_count() const { return header_.slot_count; }
  uint64_t slot_stride() const { return header_.slot_stride; }
  // Slot i's bytes where its SlotInfo's offset says (read it under the generation,
  // protocol.h); nullptr when `bytes` from there would leave the slots' area.
  // REQUIRES: i < slot_count().
  const uint8_t* slot(uint32_t i, uint64_t bytes = 0) const {
    return at(__atomic_load_n(&slot_info(i).offset, __ATOMIC_RELAXED), bytes);
  }
  const uint8_t* at(uint64_t offset, uint64_t bytes) const {
    return offset >= header_.slots_offset && offset <= header_.segment_bytes &&
                   bytes <= header_.segment_bytes - offset
               ? base_ + offset
               : nullptr;
  }
  const wire::SlotInfo& slot_info(uint32_t i) const {
    return reinterpret_cast<const wire::SlotInfo*>(base_ + header_.slot_info_offset)[i];
  }
  // Slot i's generation (protocol.h, SlotInfo), loaded with acquire: odd while the daemon
  // refills the slot.
  const uint64_t* generation_word(uint32_t i) const { return &slot_info(i).generation; }
  uint64_t generation(uint32_t i) const {
    return __atomic_load_n(generation_word(i), __ATOMIC_ACQUIRE);
  }
  // The header's live fields, as the daemon last wrote them.
  uint32_t lease_capacity() const { return live(&wire::SegmentHeader::lease_capacity); }
  uint32_t connection_share() const { return live(&wire::SegmentHeader::connection_share); }
  // The blocks one batch of a large cut should hold: three quarters of the connection
  // share, the rest for the ancestors its rebuilds pin, which the daemon counts in the
  // share too (a spatially coherent batch of n blocks has about n/7 of them); half the
  // slots from a daemon that publishes no share. At least 1.
  // In blocks of `block_bytes` (its slot class's cost, protocol.h slot_cost); without it,
  // in blocks of the largest class.
  uint32_t batch_blocks() const {
    const uint32_t share = connection_share();
    return std::max<uint32_t>(share ? share / 4 * 3 : header_.chunk_count / 2, 1);
  }
  uint32_t batch_blocks(uint64_t block_bytes) const {
    const uint32_t cls = wire::slot_class_for(header_, block_bytes);
    const uint64_t share = live(&wire::SegmentHeader::connection_share_bytes);
    if (cls >= header_.class_count || share == 0) return batch_blocks();
    const uint64_t blocks = share / std::max<uint64_t>(wire::slot_cost(header_, cls), 1);
    return static_cast<uint32_t>(std::clamp<uint64_t>(blocks / 4 * 3, 1, 0xffffffffu));
  }
  // The header's live capacity fields in bytes.
  uint64_t lease_capacity_bytes() const { return live(&wire::SegmentHeader::lease_capacity_bytes); }
  uint64_t connection_share_bytes() const { return live(&wire::SegmentHeader::connection_share_bytes); }

 private:
  SegmentView() = default;
  // A field of the mapped header as the daemon last wrote it (the copy in header_ is
  // the one read at attach).
  template <typename T>
  T live(T wire::SegmentHeader::*field) const {
    const auto* h = reinterpret_cast<const wire::SegmentHeader*>(base_);
    return __atomic_load_n(&(h->*field), __ATOMIC_RELAXED);
  }
  struct Impl;
  std::unique_ptr<Impl> impl_;
  const uint8_t* base_ = nullptr;
  wire::SegmentHeader header_{};
};

}  // namespace voltree::client
