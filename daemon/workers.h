// WorkerPool: the threads that fill slots — rebuild a block from its parent's voxels (or
// from the root), or read it back from the disk tier — and, before that, write the slot's
// evicted block to the disk tier when the server thread asked for a spill.
//
// The server thread decides everything (which job, which slot, which parent, the order by
// client priority; cache.h) and hands a worker a WorkOrder; the worker only computes and
// does I/O on memory the order gives it, then posts a Completion and wakes the server
// through an eventfd. So the pool keeps no shared state but its two queues.
//
// Thread-safety: submit/drain/event_fd from the server thread; the rest is internal.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <mutex>
#include <thread>
#include <vector>

#include "daemon/catalogue.h"
#include "daemon/disk_tier.h"
#include "storage/status.h"

namespace voltree::daemon {

struct WorkOrder {
  enum class Source : uint8_t {
    kParent,  // Reconstructor::from_parent(node, parent, out)
    kRoot,    // the root: from_parent(root, nullptr, out)
    kChain,   // Reconstructor::reconstruct(node, out): the whole parent chain
    kDisk,    // read from the disk tier; on a failed check, rebuild with reconstruct()
  };
  uint32_t job = 0;
  uint32_t job_gen = 0;
  const Dataset* dataset = nullptr;
  NodeId node;
  uint8_t* out = nullptr;  // the slot, owned by this order until its completion
  uint32_t bytes = 0;
  Source source = Source::kChain;
  const uint8_t* parent = nullptr;  // kParent: pinned for the order's lifetime
  uint32_t disk_slot = kNoSlot;     // kDisk

  // Spill first: blocks evicted for this slot (its own old block, or every block of a
  // chunk that changed class: slot_table.h) go to the disk tier from where they lie in
  // the segment, before the new block is written over them.
  struct Spill {
    uint32_t disk_slot = kNoSlot;
    uint64_t fingerprint = 0;
    NodeId node;
    uint64_t lfu = 0;
    const uint8_t* src = nullptr;
    uint32_t bytes = 0;
  };
  std::vector<Spill> spills;
};

struct Completion {
  uint32_t job = 0;
  uint32_t job_gen = 0;
  Status status;       // of filling the slot
  Status disk_status;  // kDisk: of the read (not ok: the block was rebuilt instead)
  std::vector<Status> spill_status;  // one per WorkOrder::spills entry
  bool rebuilt = false;  // reconstructed (not read from disk)
  uint64_t ns = 0;       // worker CPU time spent filling (spill and the pool's bookkeeping included)
};

class WorkerPool {
 public:
  // disk may be null (no disk tier). Completions are announced (the eventfd written)
  // together: once the oldest one not yet announced is kAnnounce old, or when fewer than
  // two orders a thread are queued (the server must hand out more before the workers run
  // dry).
  WorkerPool(int threads, DiskTier* disk);
  static constexpr std::chrono::microseconds kAnnounce{200};
  ~WorkerPool();  // stop()
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  int threads() const { return static_cast<int>(threads_.size()); }
  // Readable when completions are waiting.
  int event_fd() const { return event_fd_; }

  void submit(const WorkOrder& order);
  // Takes the completions posted so far (clears the eventfd).
  std::vector<Completion> drain();
  // Finishes the orders being worked on, drops the rest, joins the threads.
  void stop();

 private:
  void run();
  Completion work(const WorkOrder& o);

  DiskTier* disk_;
  std::vector<std::thread> threads_;
  std::mutex mu_;  // orders_, stopping_; taken before done_mu_ where both are held (run())
  std::condition_variable cv_;
  std::deque<WorkOrder> orders_;
  bool stopping_ = false;
  std::mutex done_mu_;  // done_, signalled_
  std::vector<Completion> done_;
  bool signalled_ = false;  // the eventfd was written since the last drain (done_mu_)
  std::chrono::steady_clock::time_point oldest_;  // of done_'s completions not announced (done_mu_)
  size_t low_water_;  // announce when fewer orders than this are queued
  int event_fd_ = -1;
};

}  // namespace voltree::daemon
