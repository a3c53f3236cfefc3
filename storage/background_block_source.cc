#include "storage/background_block_source.h"

#include <algorithm>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <thread>

namespace voltree {
namespace {

// One acquired cut, shared by its lease and the worker.
struct Job {
  std::vector<NodeId> cut;
  size_t next = 0;                           // first block not handed to the inner source
  std::vector<std::unique_ptr<Lease>> held;  // the inner leases: they pin what arrived
  std::vector<BlockView> arrived;            // not yet taken in by poll()
  size_t delivered = 0;                      // blocks fetched or failed so far
  std::vector<NodeId> failed;                // blocks the inner source could not rebuild
  Status first_failure = Status::Ok();       // the first of them, in words
  Status error = Status::Ok();
  bool cancelled = false;
};

struct Shared {
  std::mutex mu;
  std::condition_variable changed;  // a job progressed, or new work, or stop
  std::deque<std::shared_ptr<Job>> jobs;  // newest first
  bool stop = false;
};

class BackgroundLease final : public Lease {
 public:
  BackgroundLease(std::shared_ptr<Shared> shared, std::shared_ptr<Job> job)
      : shared_(std::move(shared)), job_(std::move(job)) {}
  ~BackgroundLease() override {
    std::lock_guard<std::mutex> lock(shared_->mu);
    job_->cancelled = true;
  }
  const std::vector<BlockView>& ready() const override { return ready_; }
  size_t pending() const override { return job_->cut.size() - ready_.size() - failed_.size(); }
  const std::vector<NodeId>& failed() const override { return failed_; }
  Result<size_t> poll() override {
    std::lock_guard<std::mutex> lock(shared_->mu);
    return take_locked();
  }
  Status wait_all(std::chrono::milliseconds timeout) override {
    std::unique_lock<std::mutex> lock(shared_->mu);
    const bool done = shared_->changed.wait_for(lock, timeout, [&] {
      return !job_->error.ok() || job_->delivered == job_->cut.size();
    });
    RETURN_IF_ERROR(job_->error);
    (void)take_locked();  // a damaged block's Corruption comes after the timeout's verdict
    if (!done) return Status::Unavailable("blocks not ready within the timeout");
    return job_->first_failure;
  }

 private:
  // REQUIRES: shared_->mu held.
  Result<size_t> take_locked() {
    RETURN_IF_ERROR(job_->error);
    const size_t n = job_->arrived.size();
    ready_.insert(ready_.end(), job_->arrived.begin(), job_->arrived.end());
    job_->arrived.clear();
    failed_ = job_->failed;
    RETURN_IF_ERROR(job_->first_failure);
    return n;
  }
  std::shared_ptr<Shared> shared_;
  std::shared_ptr<Job> job_;
  std::vector<BlockView> ready_;
  std::vector<NodeId> failed_;
};

class BackgroundSource final : public BlockSource {
 public:
  BackgroundSource(std::unique_ptr<BlockSource> inner, int batch)
      : inner_(std::move(inner)), batch_(std::max(1, batch)), shared_(std::make_shared<Shared>()) {
    worker_ = std::thread([this] { work(); });
  }
  ~BackgroundSource() override {
    {
      std::lock_guard<std::mutex> lock(shared_->mu);
      shared_->stop = true;
    }
    shared_->changed.notify_all();
    worker_.join();
  }
  Result<std::unique_ptr<Lease>> acquire(const std::vector<NodeId>& cut) override {
    auto job = std::make_shared<Job>();
    job->cut = cut;
    {
      std::lock_guard<std::mutex> lock(shared_->mu);
      shared_->jobs.push_front(job);
    }
    shared_->changed.notify_all();
    return std::unique_ptr<Lease>(new BackgroundLease(shared_, std::move(job)));
  }
  const char* kind() const override { return inner_->kind(); }
  // What a lease here holds in the end is what the inner source handed over.
  size_t max_batch_blocks() const override { return inner_->max_batch_blocks(); }

 private:
  void work() {
    std::unique_lock<std::mutex> lock(shared_->mu);
    for (;;) {
      // Drop the cancelled and finished jobs; take the newest with work left.
      std::erase_if(shared_->jobs, [](const std::shared_ptr<Job>& j) {
        return j->cancelled || !j->error.ok() || j->next == j->cut.size();
      });
      if (shared_->stop) return;
      if (shared_->jobs.empty()) {
        shared_->changed.wait(lock);
        continue;
      }
      std::shared_ptr<Job> job = shared_->jobs.front();
      const size_t begin = job->next;
      const size_t end = std::min(job->cut.size(), begin + static_cast<size_t>(batch_));
      job->next = end;
      std::vector<NodeId> part(job->cut.begin() + static_cast<ptrdiff_t>(begin),
                               job->cut.begin() + static_cast<ptrdiff_t>(end));
      lock.unlock();
      auto lease = inner_->acquire(part);  // blocks: rebuilds the batch
      lock.lock();
      if (!lease.ok()) {
        job->error = lease.status();
      } else if (!job->cancelled) {
        const std::vector<BlockView>& views = (*lease)->ready();
        job->arrived.insert(job->arrived.end(), views.begin(), views.end());
        const std::vector<NodeId>& failed = (*lease)->failed();
        if (!failed.empty() && job->first_failure.ok()) job->first_failure = (*lease)->wait_all(std::chrono::milliseconds(0));
        job->failed.insert(job->failed.end(), failed.begin(), failed.end());
        job->delivered += views.size() + failed.size();
        job->held.push_back(std::move(lease).value());
      }
      shared_->changed.notify_all();
    }
  }

  std::unique_ptr<BlockSource> inner_;
  int batch_;
  std::shared_ptr<Shared> shared_;
  std::thread worker_;
};

}  // namespace

std::unique_ptr<BlockSource> make_background_block_source(std::unique_ptr<BlockSource> inner, int batch) {
  return std::make_unique<BackgroundSource>(std::move(inner), batch);
}

}  // namespace voltree
