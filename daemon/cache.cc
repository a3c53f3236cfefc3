#include "daemon/cache.h"

#include <chrono>
#include <cstdlib>

#include <spdlog/spdlog.h>

namespace voltree::daemon {

Cache::Cache(Segment& segment, const Catalogue& catalogue, DiskTier* disk, WorkerPool& workers,
             CacheListener& listener, Options options)
    : segment_(segment),
      catalogue_(catalogue),
      disk_(disk),
      workers_(workers),
      listener_(listener),
      opt_(std::move(options)),
      table_(segment.plan(), segment.chunk_count(), segment.header()->slots_offset, opt_.lfu) {
  if (!opt_.now) {
    uint32_t period = std::max<uint32_t>(opt_.decay_seconds, 1);
    opt_.now = [period] {
      auto s = std::chrono::duration_cast<std::chrono::seconds>(
                   std::chrono::system_clock::now().time_since_epoch())
                   .count();
      return static_cast<uint32_t>(s / period);
    };
  }
  opt_.max_inflight = std::max<uint32_t>(opt_.max_inflight, 1);
  job_of_.reserve(1024);
  now_ = opt_.now();
}

void Cache::tick() { now_ = opt_.now(); }

// ---- jobs ----------------------------------------------------------------------------

JobRef Cache::new_job(const Dataset& ds, NodeId node, float priority) {
  uint32_t id;
  if (!free_jobs_.empty()) {
    id = free_jobs_.back();
    free_jobs_.pop_back();
  } else {
    id = static_cast<uint32_t>(jobs_.size());
    jobs_.emplace_back();
  }
  Job& j = jobs_[id];
  j.key = BlockKey{ds.id, node};
  j.ds = &ds;
  j.priority = priority;
  j.interest = j.requests = j.visits = 0;
  j.waiters.clear();
  j.dependents.clear();
  j.slot = j.parent_slot = j.disk_slot = kNoSlot;
  j.spill_disk_slots.clear();
  j.prefetch = false;
  j.state = JobState::kWaitingParent;  // enqueue() makes it kQueued
  job_of_[j.key] = id;
  return JobRef{id, j.gen};
}

Cache::Job* Cache::live(JobRef r) {
  if (r.id >= jobs_.size()) return nullptr;
  Job& j = jobs_[r.id];
  return j.gen == r.gen && j.state != JobState::kFree ? &j : nullptr;
}

void Cache::enqueue(uint32_t id) {
  Job& j = jobs_[id];
  if (j.state != JobState::kQueued) ++queued_;
  j.state = JobState::kQueued;
  ++j.qgen;
  queue_.push(QueueEntry{j.priority, seq_++, id, j.qgen});
}

void Cache::raise(uint32_t id, float priority) {
  Job& j = jobs_[id];
  if (priority <= j.priority) return;
  j.priority = priority;
  if (j.state == JobState::kQueued) {
    ++j.qgen;
    queue_.push(QueueEntry{j.priority, seq_++, id, j.qgen});
  } else if (j.state == JobState::kWaitingParent && j.key.node.level() > 0) {
    BlockKey pk{j.key.dataset, j.ds->store->layout().parent(j.key.node)};
    auto it = job_of_.find(pk);
    if (it != job_of_.end()) raise(it->second, priority);
  }
}

void Cache::free_job(uint32_t id) {
  Job& j = jobs_[id];
  auto it = job_of_.find(j.key);
  if (it != job_of_.end() && it->second == id) job_of_.erase(it);
  if (j.state == JobState::kQueued) --queued_;
  j.state = JobState::kFree;
  ++j.gen;
  j.waiters.clear();
  j.dependents.clear();
  free_jobs_.push_back(id);
}

void Cache::adopt(uint32_t id) {
  Job& j = jobs_[id];
  if (!j.prefetch) return;
  // Somebody wants it now: no longer a prefetch (which may be dropped, and may only take
  // cold slots), and the prefetch's own interest goes.
  j.prefetch = false;
  --j.interest;
}

void Cache::drop_interest(uint32_t id) {
  Job& j = jobs_[id];
  if (j.interest > 0) --j.interest;
  if (j.interest > 0 || j.state == JobState::kRunning) return;
  ++stats_.cancelled;
  if (j.state == JobState::kWaitingParent) {
    if (j.parent_slot != kNoSlot) {
      table_.unpin(j.parent_slot);
      j.parent_slot = kNoSlot;
    }
    BlockKey pk{j.key.dataset, j.ds->store->layout().parent(j.key.node)};
    free_job(id);
    auto it = job_of_.find(pk);
    if (it != job_of_.end()) drop_interest(it->second);
    return;
  }
  if (j.parent_slot != kNoSlot) {  // queued after its parent became ready
    table_.unpin(j.parent_slot);
    j.parent_slot = kNoSlot;
  }
  free_job(id);
}

// ---- requests ------------------------------------------------------------------------

uint32_t Cache::acquire(const Dataset& ds, NodeId node, float priority, const Waiter& w,
                        JobRef* job) {
  BlockKey key{ds.id, node};
  uint32_t s = table_.find(key);
  if (s != kNoSlot && table_.slot(s).state == SlotState::kReady) {
    table_.visit(s, now_);
    table_.pin(s);
    ++stats_.ram_hits;
    return s;
  }
  uint32_t id;
  auto it = job_of_.find(key);
  if (it != job_of_.end()) {
    id = it->second;
    ++stats_.coalesced;
    adopt(id);
  } else {
    id = new_job(ds, node, priority).id;
    enqueue(id);
  }
  Job& j = jobs_[id];
  j.waiters.push_back(w);
  ++j.interest;
  ++j.requests;
  ++j.visits;
  raise(id, priority);
  *job = JobRef{id, j.gen};
  return kNoSlot;
}

void Cache::unpin(uint32_t slot) { table_.unpin(slot); }

void Cache::forget(JobRef job) {
  if (live(job)) drop_interest(job.id);
}

int Cache::prefetch(const Dataset& ds, const std::vector<NodeId>& nodes, int max_jobs) {
  int n = 0;
  for (NodeId node : nodes) {
    if (n >= max_jobs) break;
    BlockKey key{ds.id, node};
    if (table_.find(key) != kNoSlot || job_of_.count(key)) continue;
    if (node.level() > 0) {
      uint32_t ps = table_.find(BlockKey{ds.id, ds.store->layout().parent(node)});
      if (ps == kNoSlot || table_.slot(ps).state != SlotState::kReady) continue;
    }
    uint32_t id = new_job(ds, node, -1.0f).id;
    jobs_[id].prefetch = true;
    jobs_[id].interest = 1;
    enqueue(id);
    ++n;
  }
  if (n > 0) dispatch();
  return n;
}

// ---- dispatch ------------------------------------------------------------------------

// How many queue entries dispatch() looks past to find a job away from the running ones.
constexpr size_t kSpreadLookahead = 8;

bool Cache::near_running(const Job& j) const {
  const Int3 p = j.key.node.position();
  for (uint32_t r : running_ids_) {
    const BlockKey& k = jobs_[r].key;
    if (k.dataset != j.key.dataset || k.node.level() != j.key.node.level()) continue;
    const Int3 q = k.node.position();
    if (std::abs(q.x - p.x) <= 2 && std::abs(q.y - p.y) <= 2 && std::abs(q.z - p.z) <= 2) return true;
  }
  return false;
}

// Starts queued jobs, highest priority first, while orders may be in flight. With
// opt_.spread, a job whose block is near a running one is set aside for a job of the same
// priority further on (a cut's blocks of equal priority arrive in spatial order, so they
// would otherwise be rebuilt side by side, each worker waiting for the apron neighbours the
// other is decoding: 1.05-1.2x slower with two threads, voltree_bench_decode --threads 2).
// A job of lower priority is never started before one set aside, and when every job in
// reach is near, the first set aside goes anyway, so no worker is kept idle.
void Cache::dispatch() {
  set_aside_.clear();
  while (running_ < opt_.max_inflight && (!queue_.empty() || !set_aside_.empty())) {
    QueueEntry e;
    bool forced = false;
    if (!queue_.empty() && set_aside_.size() < kSpreadLookahead &&
        (set_aside_.empty() || !(queue_.top().priority < set_aside_.front().priority))) {
      e = queue_.top();
      queue_.pop();
    } else {
      e = set_aside_.front();
      set_aside_.erase(set_aside_.begin());
      forced = true;
    }
    Job& j = jobs_[e.job];
    if (j.state != JobState::kQueued || e.qgen != j.qgen) continue;  // stale entry
    if (j.interest == 0) {
      ++stats_.cancelled;
      free_job(e.job);
      continue;
    }
    if (opt_.spread && !forced && !running_ids_.empty() && near_running(j)) {
      set_aside_.push_back(e);
      continue;
    }
    Dispatch d = start(e.job);
    if (d == Dispatch::kNoSlot) {
      queue_.push(e);  // every slot is pinned or filling: wait for a release or completion
      break;
    }
  }
  for (const QueueEntry& e : set_aside_) queue_.push(e);
  set_aside_.clear();
}

Cache::Dispatch Cache::start(uint32_t id) {
  const uint32_t now = now_;
  const Dataset& ds = *jobs_[id].ds;
  const NodeId node = jobs_[id].key.node;
  WorkOrder o;

  uint32_t dslot = disk_ ? disk_->find(ds.fingerprint, node) : kNoSlot;
  bool pinned_parent_now = false;
  if (dslot != kNoSlot) {
    o.source = WorkOrder::Source::kDisk;
  } else if (node.level() == 0) {
    o.source = WorkOrder::Source::kRoot;
  } else {
    o.source = WorkOrder::Source::kParent;
    if (jobs_[id].parent_slot == kNoSlot) {
      BlockKey pk{ds.id, ds.store->layout().parent(node)};
      uint32_t ps = table_.find(pk);
      if (ps != kNoSlot && table_.slot(ps).state == SlotState::kReady) {
        table_.pin(ps);
        jobs_[id].parent_slot = ps;
        pinned_parent_now = true;
      } else if (jobs_[id].prefetch) {
        ++stats_.cancelled;
        free_job(id);
        return Dispatch::kDropped;
      } else {
        // Build the parent first (and cache it); this job waits for it.
        --queued_;
        jobs_[id].state = JobState::kWaitingParent;
        float pr = jobs_[id].priority;
        uint32_t gen = jobs_[id].gen;
        auto it = job_of_.find(pk);
        uint32_t pid;
        if (it != job_of_.end()) {
          pid = it->second;
        } else {
          pid = new_job(ds, pk.node, pr).id;  // may grow jobs_: no Job& held here
          enqueue(pid);
        }
        adopt(pid);
        jobs_[pid].dependents.push_back(JobRef{id, gen});
        ++jobs_[pid].interest;
        raise(pid, pr);
        return Dispatch::kWaiting;
      }
    }
  }

  Job& j = jobs_[id];
  const uint64_t lfu0 = lfu_new(now, j.prefetch ? kLfuPrefetch : kLfuInit);
  const uint32_t max_rank = j.prefetch ? (uint32_t{kLfuPrefetch} << 16) : 0xffffffffu;
  auto alloc = table_.allocate(j.key, ds.slot_class, lfu0, now, max_rank);
  if (!alloc) {
    if (j.prefetch || pinned_parent_now) {
      if (j.parent_slot != kNoSlot) table_.unpin(j.parent_slot);
      j.parent_slot = kNoSlot;
    }
    if (j.prefetch) {
      ++stats_.cancelled;
      free_job(id);
      return Dispatch::kDropped;
    }
    return Dispatch::kNoSlot;
  }
  if (dslot != kNoSlot) {
    disk_->begin_read(dslot);  // before any reserve below, so that it is not evicted
    j.disk_slot = dslot;
    o.disk_slot = dslot;
  }
  // Clients that still read an evicted block (a lease lost with its connection) see its
  // slot's generation change (protocol.h, SlotInfo) before any byte of it is overwritten;
  // the slots of a chunk that changed class say "no block" at their new offsets.
  for (const SlotTable::Victim& v : alloc->victims) {
    spill(v, now, &o, &j);
    if (v.slot == alloc->slot) continue;
    segment_.begin_fill(v.slot);
    write_slot_info(v.slot, BlockKey{client::wire::kNoDataset, NodeId(0)}, 0, table_.offset(v.slot));
  }
  for (uint32_t r : alloc->retired) {
    segment_.begin_fill(r);
    write_slot_info(r, BlockKey{client::wire::kNoDataset, NodeId(0)}, 0, table_.offset(r));
  }
  segment_.begin_fill(alloc->slot);
  table_.set_job(alloc->slot, id);
  j.slot = alloc->slot;
  j.state = JobState::kRunning;
  --queued_;
  ++running_;
  running_ids_.push_back(id);

  o.job = id;
  o.job_gen = j.gen;
  o.dataset = &ds;
  o.node = node;
  o.out = segment_.at(alloc->offset);
  o.bytes = ds.block_bytes;
  if (o.source == WorkOrder::Source::kParent) o.parent = segment_.at(table_.offset(j.parent_slot));
  workers_.submit(o);
  return Dispatch::kStarted;
}

// ---- completions ---------------------------------------------------------------------

void Cache::on_worker_events() {
  tick();
  for (const Completion& c : workers_.drain()) finish(c);
  dispatch();
}

void Cache::spill(const SlotTable::Victim& v, uint32_t now, WorkOrder* o, Job* j) {
  if (!disk_) return;
  const Dataset* vds = catalogue_.get(v.key.dataset);
  uint32_t have = disk_->find(vds->fingerprint, v.key.node);
  if (have != kNoSlot) {
    disk_->update_lfu(have, v.lfu);
  } else if (auto r = disk_->reserve(vds->fingerprint, v.key.node, v.lfu, vds->block_bytes, now)) {
    o->spills.push_back(WorkOrder::Spill{*r, vds->fingerprint, v.key.node, v.lfu,
                                         segment_.at(v.offset), vds->block_bytes});
    j->spill_disk_slots.push_back(*r);
  }
}

void Cache::write_slot_info(uint32_t slot, const BlockKey& key, uint32_t bytes, uint64_t offset) {
  client::wire::SlotInfo* si = segment_.slot_info(slot);
  si->node = key.node.raw();
  si->dataset = key.dataset;
  si->bytes = bytes;
  si->offset = offset;
  segment_.end_fill(slot);  // the generation last: even, the new block described
}

void Cache::finish(const Completion& c) {
  if (c.job >= jobs_.size()) return;
  Job& j = jobs_[c.job];
  if (j.gen != c.job_gen || j.state != JobState::kRunning) return;
  const uint32_t now = now_;
  --running_;
  std::erase(running_ids_, c.job);
  table_.end_spills(j.slot);  // the worker is done with the victims' bytes
  for (size_t i = 0; i < j.spill_disk_slots.size(); ++i) {
    const Status& st = i < c.spill_status.size() ? c.spill_status[i] : Status::Internal("no spill");
    disk_->commit(j.spill_disk_slots[i], st);
    if (st.ok()) ++stats_.spilled;
  }
  bool from_disk = false;
  uint64_t lfu = lfu_new(now, j.prefetch ? kLfuPrefetch : kLfuInit);
  if (j.disk_slot != kNoSlot) {
    from_disk = c.disk_status.ok();
    if (from_disk) lfu = disk_->lfu(j.disk_slot);
    if (c.disk_status.IsCorruption()) ++stats_.disk_corrupt;
    disk_->end_read(j.disk_slot, c.disk_status);
  }
  if (j.parent_slot != kNoSlot) {
    table_.unpin(j.parent_slot);
    j.parent_slot = kNoSlot;
  }
  if (!c.status.ok()) {
    spdlog::error("rebuilding {} of {}: {}", j.key.node.ToString(), j.ds->path,
                  c.status.ToString());
    write_slot_info(j.slot, BlockKey{client::wire::kNoDataset, NodeId(0)}, 0, table_.offset(j.slot));
    table_.release(j.slot);
    fail(c.job, c.status);
    return;
  }
  if (c.rebuilt) {
    ++stats_.reconstructed;
    stats_.reconstruct_bytes += j.ds->block_bytes;
    stats_.reconstruct_ns += c.ns;
  }
  for (uint32_t v = 0; v < j.visits; ++v) lfu = lfu_visit(lfu, now, opt_.lfu);
  const uint32_t slot = j.slot;
  table_.set_lfu(slot, lfu);
  write_slot_info(slot, j.key, j.ds->block_bytes, table_.offset(slot));
  table_.mark_ready(slot);
  ++made_resident_;
  (from_disk ? stats_.disk_hits : stats_.misses) += j.requests;
  if (j.prefetch && j.requests == 0) ++stats_.prefetched;

  std::vector<Waiter> waiters = std::move(j.waiters);
  std::vector<JobRef> dependents = std::move(j.dependents);
  free_job(c.job);
  for (const Waiter& w : waiters) {
    table_.pin(slot);
    if (!listener_.on_block(w, slot, Status::Ok())) table_.unpin(slot);
  }
  for (JobRef d : dependents) {
    Job* dj = live(d);
    if (!dj || dj->state != JobState::kWaitingParent) continue;
    table_.pin(slot);
    dj->parent_slot = slot;
    enqueue(d.id);
  }
}

void Cache::fail(uint32_t id, const Status& s) {
  Job& j = jobs_[id];
  stats_.failed += j.requests;
  std::vector<Waiter> waiters = std::move(j.waiters);
  std::vector<JobRef> dependents = std::move(j.dependents);
  if (j.parent_slot != kNoSlot) {
    table_.unpin(j.parent_slot);
    j.parent_slot = kNoSlot;
  }
  free_job(id);
  for (const Waiter& w : waiters) listener_.on_block(w, kNoSlot, s);
  for (JobRef d : dependents) {
    Job* dj = live(d);
    if (dj && dj->state == JobState::kWaitingParent) {
      fail(d.id, s.WithContext("parent of " + dj->key.node.ToString()));
    }
  }
}

}  // namespace voltree::daemon
