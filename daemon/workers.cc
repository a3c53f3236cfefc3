#include "daemon/workers.h"

#include <sys/eventfd.h>
#include <unistd.h>

#include <time.h>

#include <chrono>
#include <csignal>

namespace voltree::daemon {

WorkerPool::WorkerPool(int threads, DiskTier* disk)
    : disk_(disk), low_water_(2 * static_cast<size_t>(std::max(threads, 1))) {
  event_fd_ = ::eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
  for (int i = 0; i < std::max(threads, 1); ++i) threads_.emplace_back([this] { run(); });
}

WorkerPool::~WorkerPool() {
  stop();
  if (event_fd_ >= 0) ::close(event_fd_);
}

void WorkerPool::submit(const WorkOrder& order) {
  {
    std::lock_guard<std::mutex> l(mu_);
    orders_.push_back(order);
  }
  cv_.notify_one();
}

std::vector<Completion> WorkerPool::drain() {
  uint64_t v;
  while (::read(event_fd_, &v, sizeof(v)) > 0) {
  }
  std::vector<Completion> out;
  std::lock_guard<std::mutex> l(done_mu_);
  out.swap(done_);
  signalled_ = false;  // the next completion decides afresh (run())
  return out;
}

void WorkerPool::stop() {
  {
    std::lock_guard<std::mutex> l(mu_);
    if (stopping_ && threads_.empty()) return;
    stopping_ = true;
    orders_.clear();
  }
  cv_.notify_all();
  for (auto& t : threads_) t.join();
  threads_.clear();
}

namespace {
// CPU time of this thread: what the rebuilds cost, whatever else the machine runs. A
// system call, not the vDSO (~2 us here): read once per order.
uint64_t thread_cpu_ns() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<uint64_t>(ts.tv_sec) * 1000000000ull + static_cast<uint64_t>(ts.tv_nsec);
}
}  // namespace

void WorkerPool::run() {
  // Each completion's ns is this thread's CPU time since the previous one: the order, and
  // the pool's own bookkeeping around it (waiting costs no CPU time).
  uint64_t mark = thread_cpu_ns();
  for (;;) {
    WorkOrder o;
    {
      std::unique_lock<std::mutex> l(mu_);
      cv_.wait(l, [this] { return stopping_ || !orders_.empty(); });
      if (stopping_) return;
      o = orders_.front();
      orders_.pop_front();
    }
    Completion c = work(o);
    const uint64_t now = thread_cpu_ns();
    c.ns = now - mark;
    mark = now;
    bool wake;
    {
      // Both queues at one instant (lock order: mu_, then done_mu_; nothing takes them the
      // other way round). An order counted here is taken, and completes, after this push.
      // Counted in a section of its own, the count could be stale by the push: the other
      // worker may have finished both orders meanwhile, and this completion then waited,
      // unannounced, for the next batch's (the server slept 60 s on a lease of ten blocks:
      // SlotClasses.BlocksSpilledWhenTheirChunkChangesClassComeBackBitIdentical under ASan).
      std::lock_guard<std::mutex> l(mu_);
      std::lock_guard<std::mutex> d(done_mu_);
      const size_t queued = orders_.size();
      const auto at = std::chrono::steady_clock::now();
      if (done_.empty()) oldest_ = at;
      done_.push_back(std::move(c));
      // Each wake-up costs the server a round (epoll, drain, dispatch, a kReady send) and
      // this thread the write, ~20 us in all here, half a rebuild of a 32^3 block: so
      // completions are announced together, the oldest waiting at most kAnnounce and one
      // more rebuild. While low_water_ or more orders are queued, one of them completes
      // after this and looks again; with fewer, the server must refill, so it is woken now.
      // No completion is left behind: the last of the queue always finds queued == 0.
      wake = !signalled_ && (queued < low_water_ || at - oldest_ >= kAnnounce);
      signalled_ = signalled_ || wake;
    }
    if (wake) {
      uint64_t one = 1;
      ssize_t w = ::write(event_fd_, &one, sizeof(one));
      (void)w;  // eventfd writes only fail on overflow, which 2^64 posts can't reach
    }
  }
}

Completion WorkerPool::work(const WorkOrder& o) {
  Completion c;
  c.job = o.job;
  c.job_gen = o.job_gen;
  // Never let an exception out of a worker: it would terminate the daemon.
  try {
    if (disk_) {
      for (const WorkOrder::Spill& s : o.spills) {
        c.spill_status.push_back(
            disk_->write_block(s.disk_slot, s.fingerprint, s.node, s.lfu, s.src, s.bytes));
      }
    }
    const Reconstructor& rec = *o.dataset->reconstructor;
    switch (o.source) {
      case WorkOrder::Source::kParent:
        c.status = rec.from_parent(o.node, o.parent, o.out);
        c.rebuilt = true;
        break;
      case WorkOrder::Source::kRoot:
        c.status = rec.from_parent(o.node, nullptr, o.out);
        c.rebuilt = true;
        break;
      case WorkOrder::Source::kChain:
        c.status = rec.reconstruct(o.node, o.out);
        c.rebuilt = true;
        break;
      case WorkOrder::Source::kDisk:
        c.disk_status = disk_ ? disk_->read_block(o.disk_slot, o.dataset->fingerprint, o.node,
                                                  o.out, o.bytes)
                              : Status::Internal("no disk tier");
        if (!c.disk_status.ok()) {
          c.status = rec.reconstruct(o.node, o.out);  // never serve what failed its check
          c.rebuilt = true;
        }
        break;
    }
  } catch (const std::exception& e) {
    c.status = Status::Internal(std::string("worker: ") + e.what());
  }
  return c;
}

}  // namespace voltree::daemon
