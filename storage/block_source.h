// BlockSource: how a viewer gets the reconstructed voxels of a cut. Two implementations:
// the daemon's (client/, zero-copy views into the shared segment) and the local one here
// (reconstructs in-process from the store, with a small private cache). Every tool takes
// a BlockSource, so it works with no daemon running.
#pragma once

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <memory>
#include <utility>
#include <vector>

#include "storage/node_id.h"
#include "storage/status.h"
#include "storage/store.h"
#include "storage/types.h"

namespace voltree {

// A read-only view of one node's voxels with the apron (layout.h).
// Lifetime: valid until the Lease that handed it out is destroyed.
struct BlockView {
  NodeId id;
  const void* voxels = nullptr;  // (dims.x * dims.y * dims.z) values of dtype
  DataType dtype = DataType::kU8;
  Dims3 dims;                    // with the apron: block + 2 on every axis
  int level = 0;
  Box3 world_box;                // in full-resolution voxels (Layout::world_box)
  // The daemon's blocks: the slot's generation in the segment (client/protocol.h,
  // SlotInfo) and its value when the view was made. Null for the local source, whose
  // buffers cannot be reused under a lease.
  const uint64_t* generation = nullptr;
  uint64_t expected_generation = 0;

  // Seqlock check: true while the voxels are this block's. Call it after reading them
  // (and before, to skip the read): false means the daemon reused the slot — the lease was
  // lost with its connection — and whatever was read must be thrown away.
  bool intact() const {
    if (!generation) return true;
    __atomic_thread_fence(__ATOMIC_ACQUIRE);  // the voxel reads before the load below
    return __atomic_load_n(generation, __ATOMIC_RELAXED) == expected_generation;
  }
  // intact() as a Status (Unavailable, naming the block).
  Status check() const {
    if (intact()) return Status::Ok();
    return Status::Unavailable("the daemon's slot of " + id.ToString() +
                               " was reused under its lease (the connection was lost)");
  }
};

// Copies a view's voxels (bytes of them) to dst, checked before and after the copy: a
// block whose slot was reused meanwhile is Unavailable, never wrong bytes.
inline Status copy_block(const BlockView& v, void* dst, size_t bytes) {
  RETURN_IF_ERROR(v.check());
  std::memcpy(dst, v.voxels, bytes);
  return v.check();
}

// The blocks of one acquired cut. Pins them (they are not evicted) until destroyed.
class Lease {
 public:
  virtual ~Lease() = default;
  // Views of the blocks ready so far, in no particular order.
  virtual const std::vector<BlockView>& ready() const = 0;
  // Blocks asked for and neither ready nor failed yet.
  virtual size_t pending() const = 0;
  // Blocks of the cut that cannot be rebuilt: damaged data in the store at the block or at
  // an ancestor it is rebuilt from (`voltree verify` lists them). They are never handed
  // out; the rest of the cut is. wait_all and poll report the first of them as Corruption
  // once it is known (and on every call after), so a caller that can do without them takes
  // ready() and failed() after that Corruption (render/frame.h draws their parents).
  virtual const std::vector<NodeId>& failed() const {
    static const std::vector<NodeId> kNone;
    return kNone;
  }
  // Waits until no block is pending or the timeout passes (Unavailable then).
  virtual Status wait_all(std::chrono::milliseconds timeout) = 0;
  // Takes in what became ready since the last call without blocking; returns how many.
  virtual Result<size_t> poll() = 0;
  // Whether every view handed out still holds its block (BlockView::intact) and the lease
  // still pins them: Unavailable once the daemon's connection is lost. wait_all and poll
  // report the same; the local source's leases are always valid.
  virtual Status check() const { return Status::Ok(); }
};

class BlockSource {
 public:
  virtual ~BlockSource() = default;
  // Acquires the blocks of a cut, most important first (the order is the priority).
  // Non-blocking: resident blocks are ready at once, the rest are rebuilt in that order.
  // Errors: InvalidArgument for an id not in the store. A damaged block is not an error of
  // the acquire: the lease reports it (Lease::failed).
  virtual Result<std::unique_ptr<Lease>> acquire(const std::vector<NodeId>& cut) = 0;
  // Publishes the viewer's current per-node visibility (daemon: prefetch hints). The
  // local source ignores it.
  virtual Status publish_visibility(const std::vector<std::pair<NodeId, float>>& visibility) {
    (void)visibility;
    return Status::Ok();
  }
  // "local" or "daemon".
  virtual const char* kind() const = 0;
  // The most blocks one lease should hold, so that a caller may keep two at once (one being
  // drawn, the next being rebuilt) within the source's own bound: the daemon's share of its
  // cache, the local source's cache. A larger cut is acquired in parts of at most this
  // many (render/frame.h streams them); the daemon refuses a larger acquire. 0: no bound.
  virtual size_t max_batch_blocks() const { return 0; }
  // Whether this source served blocks over a connection to voltreed that is now gone (a
  // daemon's source whose daemon exited or closed it). Others: false.
  virtual bool connection_lost() const { return false; }
  // A source that reconnects (client/reconnecting_source.h): how many times it replaced a
  // lost connection (a reconnect or the local fallback). Any other source: -1.
  virtual int reconnections() const { return -1; }
};

// In-process source over `store` (which must outlive it), keeping up to cache_bytes of
// reconstructed blocks (parents included, so a cut rebuilds each ancestor once).
std::unique_ptr<BlockSource> make_local_block_source(const Store& store, size_t cache_bytes);

}  // namespace voltree
