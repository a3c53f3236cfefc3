// Cache: the block state machine of voltreed — RAM tier (slot table over the segment),
// disk tier, rebuild jobs and their priority queue. The server thread owns it; nothing
// here is thread-safe, and nothing here blocks: acquire() answers from the RAM tier at
// once and queues the rest (docs/DESIGN.md: "acquire is non-blocking").
//
// A block (dataset, node) is in one of these states (daemon/README.md draws them):
//
//   absent ─acquire─► queued ─dispatch─► running ─worker done─► ready ──evict──► absent
//                       │  ▲                                       │          (spilled to
//                       │  └── parent ready ◄─ waiting-parent ◄────┘           disk tier)
//                       └───────────────► (nobody wants it any more: cancelled)
//
// A job rebuilds one block. At dispatch, in client priority order, it takes its source:
// the disk tier if the block is there (checksummed read), else its parent's voxels if the
// parent is resident in RAM (pinned for the job), else it waits for a job that builds the
// parent first (so a cut rebuilds each ancestor once and caches it). Requests for a block
// that already has a job join it (coalescing). A job nobody waits for any more is
// dropped before it runs.
//
// Pins: a lease entry that was handed a slot holds one pin on it; a running job holds one
// on its parent. A pinned slot is never evicted.
#pragma once

#include <cstdint>
#include <functional>
#include <queue>
#include <unordered_map>
#include <vector>

#include "daemon/catalogue.h"
#include "daemon/disk_tier.h"
#include "daemon/lfu.h"
#include "daemon/segment.h"
#include "daemon/slot_table.h"
#include "daemon/workers.h"

namespace voltree::daemon {

// Who waits for a block: entry `index` of lease `lease` of connection `conn`.
struct Waiter {
  uint64_t conn = 0;
  uint32_t lease = 0;
  uint32_t index = 0;
};

// A job by id and generation (ids are reused; a stale reference is ignored).
struct JobRef {
  uint32_t id = kNoJob;
  uint32_t gen = 0;
  bool valid() const { return id != kNoJob; }
};

class CacheListener {
 public:
  virtual ~CacheListener() = default;
  // The block of `w` is ready in `slot` (status ok) or could not be built (slot kNoSlot).
  // Returns true if the waiter still wants it; the cache then pins the slot for it.
  virtual bool on_block(const Waiter& w, uint32_t slot, const Status& status) = 0;
};

struct CacheStats {
  uint64_t ram_hits = 0, disk_hits = 0, misses = 0, coalesced = 0;
  uint64_t spilled = 0, reconstructed = 0, reconstruct_bytes = 0, reconstruct_ns = 0;
  uint64_t prefetched = 0, cancelled = 0, failed = 0;
  uint64_t disk_corrupt = 0;
};

class Cache {
 public:
  struct Options {
    LfuParams lfu;
    uint32_t decay_seconds = 60;  // one LFU counter step off per this many idle seconds
    uint32_t max_inflight = 4;    // orders handed to the workers at once
    // Among jobs of equal priority, start first those away from the running ones (with
    // more than one worker: two side by side wait for each other's apron neighbours).
    bool spread = false;
    // The clock in decay periods (tests replace it).
    std::function<uint32_t()> now;
  };

  // segment, catalogue, workers and listener must outlive the cache; disk may be null.
  Cache(Segment& segment, const Catalogue& catalogue, DiskTier* disk, WorkerPool& workers,
        CacheListener& listener, Options options);

  // One entry of an acquired cut: returns the pinned slot if resident (a visit), else
  // kNoSlot with *job set to the job that will announce it through the listener.
  // REQUIRES: ds.geometry.exists(node).
  uint32_t acquire(const Dataset& ds, NodeId node, float priority, const Waiter& w,
                   JobRef* job);
  // Drops a pin taken by acquire() or by the listener.
  void unpin(uint32_t slot);
  // A waiter of `job` went away (its lease was released before the block was ready).
  void forget(JobRef job);

  // Hands queued jobs to idle workers. Call after a batch of acquires and releases.
  void dispatch();
  // Takes the workers' completions, announces ready blocks, dispatches more.
  void on_worker_events();

  // Queues rebuilds of the given nodes at the lowest priority, only into free slots or
  // slots of blocks that aged below the prefetch level, and only where the parent is
  // resident. Returns how many it queued.
  int prefetch(const Dataset& ds, const std::vector<NodeId>& nodes, int max_jobs);

  // Reads the clock (once per batch of requests: a cut of 1000 blocks reads it once).
  void tick();

  bool busy() const { return running_ > 0 || queued_ > 0; }
  // Blocks made resident so far (rebuilt or read back from the disk tier): a change means
  // some cut's rebuilds may need fewer parents than when it was last counted.
  uint64_t made_resident() const { return made_resident_; }
  uint32_t queued_jobs() const { return queued_; }
  uint32_t running_jobs() const { return running_; }
  uint32_t max_inflight() const { return opt_.max_inflight; }
  const SlotTable& slots() const { return table_; }
  const CacheStats& stats() const { return stats_; }
  uint32_t now() const { return now_; }

 private:
  enum class JobState : uint8_t { kFree, kQueued, kWaitingParent, kRunning };
  struct Job {
    BlockKey key;
    const Dataset* ds = nullptr;
    float priority = 0;
    uint32_t gen = 0;
    uint32_t qgen = 0;       // queue entries with another qgen are stale
    uint32_t interest = 0;   // live waiters + dependents + 1 for a prefetch
    uint32_t requests = 0;   // client acquires of this block (for the hit/miss counters)
    uint32_t visits = 0;     // visits to apply once ready
    std::vector<Waiter> waiters;
    std::vector<JobRef> dependents;  // jobs that need this block as their parent
    uint32_t slot = kNoSlot;
    uint32_t parent_slot = kNoSlot;  // pinned while the job needs it
    uint32_t disk_slot = kNoSlot;
    std::vector<uint32_t> spill_disk_slots;  // one per WorkOrder::spills entry
    bool prefetch = false;
    JobState state = JobState::kFree;
  };
  struct QueueEntry {
    float priority;
    uint64_t seq;
    uint32_t job;
    uint32_t qgen;
    bool operator<(const QueueEntry& o) const {  // max-heap: high priority, then FIFO
      return priority != o.priority ? priority < o.priority : seq > o.seq;
    }
  };

  JobRef new_job(const Dataset& ds, NodeId node, float priority);
  Job* live(JobRef r);
  void enqueue(uint32_t id);
  void raise(uint32_t id, float priority);
  void adopt(uint32_t id);  // a waiter or dependent joins a prefetch job
  void drop_interest(uint32_t id);
  void free_job(uint32_t id);
  // false: the job must wait (parent queued, or no slot); true: handed to a worker or gone.
  enum class Dispatch { kStarted, kWaiting, kNoSlot, kDropped };
  Dispatch start(uint32_t id);
  // Whether the job's block is within two blocks of a running one at its level (of one
  // dataset): the two would rebuild the same apron neighbours, and one waits for the other.
  bool near_running(const Job& j) const;
  void finish(const Completion& c);
  void fail(uint32_t id, const Status& s);
  void write_slot_info(uint32_t slot, const BlockKey& key, uint32_t bytes, uint64_t offset);
  // The spill of one evicted block, if the disk tier takes it (else its LFU word is kept).
  void spill(const SlotTable::Victim& v, uint32_t now, WorkOrder* o, Job* j);

  Segment& segment_;
  const Catalogue& catalogue_;
  DiskTier* disk_;
  WorkerPool& workers_;
  CacheListener& listener_;
  Options opt_;
  SlotTable table_;
  std::vector<Job> jobs_;
  std::vector<uint32_t> free_jobs_;
  std::unordered_map<BlockKey, uint32_t, BlockKeyHash> job_of_;
  std::priority_queue<QueueEntry> queue_;
  std::vector<uint32_t> running_ids_;    // jobs handed to the workers
  std::vector<QueueEntry> set_aside_;    // dispatch()'s scratch
  uint64_t seq_ = 0;
  uint32_t now_ = 0;  // decay periods, as of the last tick()
  uint32_t queued_ = 0, running_ = 0;
  uint64_t made_resident_ = 0;
  CacheStats stats_;
};

}  // namespace voltree::daemon
