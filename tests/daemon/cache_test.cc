// The cache state machine in-process, over the real CT store, real workers, a real
// segment and a real disk tier: rebuilt bytes equal direct reconstruction, coalescing,
// ancestors cached, priority order, cancellation, spilling and the disk tier's checks.
#include "daemon/cache.h"

#include <fcntl.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <unistd.h>

#include <algorithm>
#include <cstring>

#include "integration/daemon_harness.h"
#include "storage/reconstruct.h"

namespace voltree::daemon {
namespace {

using testing_daemon::TempDir;

struct Event {
  Waiter w;
  uint32_t slot;
  Status status;
};

class Recorder final : public CacheListener {
 public:
  bool on_block(const Waiter& w, uint32_t slot, const Status& s) override {
    events.push_back({w, slot, s});
    return want;
  }
  std::vector<Event> events;
  bool want = true;
};

class CacheTest : public ::testing::Test {
 protected:
  void build(uint32_t slots, int workers, uint32_t inflight, uint32_t disk_slots = 0, bool spread = false) {
    store_path_ = testing_daemon::ct_store(32);
    ASSERT_FALSE(store_path_.empty());
    ASSERT_TRUE(catalogue_.add(store_path_).ok());
    ds_ = catalogue_.get(0);
    Segment::Options so;
    so.slot_count = slots;
    so.slot_bytes = ds_->block_bytes;
    auto seg = Segment::Create("/voltreed-cachetest-" + std::to_string(::getpid()), so);
    ASSERT_TRUE(seg.ok()) << seg.status().ToString();
    segment_ = std::move(seg).value();
    if (disk_slots) {
      DiskTier::Options d;
      d.dir = dir_ / "spill";
      d.payload_capacity = ds_->block_bytes;
      d.capacity_bytes = kDiskHeaderBytes + uint64_t{disk_slots} * ((ds_->block_bytes + 64 + 4095) / 4096 * 4096);
      auto t = DiskTier::Open(d);
      ASSERT_TRUE(t.ok()) << t.status().ToString();
      disk_ = std::move(t).value();
    }
    workers_ = std::make_unique<WorkerPool>(workers, disk_.get());
    Cache::Options co;
    co.max_inflight = inflight;
    co.spread = spread;
    co.now = [this] { return now_; };
    cache_ = std::make_unique<Cache>(*segment_, catalogue_, disk_.get(), *workers_, rec_, co);
    ref_ = std::make_unique<Reconstructor>(*ds_->store);
  }
  void TearDown() override {
    if (workers_) workers_->stop();
    cache_.reset();
  }

  // Runs the completion loop until `events` notifications arrived (10 s at most).
  void pump(size_t events) {
    auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (rec_.events.size() < events && std::chrono::steady_clock::now() < deadline) {
      pollfd p{workers_->event_fd(), POLLIN, 0};
      ::poll(&p, 1, 50);
      cache_->on_worker_events();
    }
    ASSERT_GE(rec_.events.size(), events) << "notifications missing";
  }
  // Waits until no job is queued or running.
  void drain() {
    auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (cache_->busy() && std::chrono::steady_clock::now() < deadline) {
      pollfd p{workers_->event_fd(), POLLIN, 0};
      ::poll(&p, 1, 50);
      cache_->on_worker_events();
    }
    ASSERT_FALSE(cache_->busy());
  }

  // Acquires a cut, waits for it, and returns the slot of each entry (pinned).
  std::vector<uint32_t> get(const std::vector<NodeId>& cut, uint32_t lease = 1) {
    std::vector<uint32_t> slots(cut.size(), kNoSlot);
    size_t before = rec_.events.size(), pending = 0;
    for (uint32_t i = 0; i < cut.size(); ++i) {
      JobRef j;
      uint32_t s = cache_->acquire(*ds_, cut[i], 1.0f, Waiter{1, lease, i}, &j);
      if (s != kNoSlot) {
        slots[i] = s;
      } else {
        ++pending;
      }
    }
    cache_->dispatch();
    pump(before + pending);
    for (size_t e = before; e < rec_.events.size(); ++e) {
      const Event& ev = rec_.events[e];
      EXPECT_TRUE(ev.status.ok()) << ev.status.ToString();
      if (ev.w.lease == lease) slots[ev.w.index] = ev.slot;
    }
    return slots;
  }
  void release(const std::vector<uint32_t>& slots) {
    for (uint32_t s : slots) {
      if (s != kNoSlot) cache_->unpin(s);
    }
    cache_->dispatch();
  }
  void expect_bytes(NodeId n, uint32_t slot) {
    std::vector<uint8_t> want(ref_->block_bytes());
    ASSERT_TRUE(ref_->reconstruct(n, want.data()).ok());
    ASSERT_NE(slot, kNoSlot);
    EXPECT_EQ(0, std::memcmp(segment_->slot(slot), want.data(), want.size())) << n.ToString();
    EXPECT_EQ(segment_->slot_info(slot)->node, n.raw());
    EXPECT_EQ(segment_->slot_info(slot)->bytes, ref_->block_bytes());
  }
  std::vector<NodeId> level(int l) { return ds_->store->layout().level_nodes(l); }

  // One worker, two orders in flight: the eight leaves of the row y = z = 0, their parents
  // cached, all of one priority (or with priority rising with x). Returns the row indices
  // in the order they completed (the worker runs orders first in, first out), each checked
  // against direct rebuilds.
  std::vector<uint32_t> row_order(bool spread, bool rising_priority = false) {
    build(400, 1, 2, 0, spread);
    auto warm = get(level(2));
    release(warm);
    drain();
    rec_.events.clear();
    std::vector<NodeId> row;
    for (int64_t x = 0; x < 8; ++x) row.push_back(NodeId::Make(3, x, 0, 0));
    for (uint32_t i = 0; i < row.size(); ++i) {
      JobRef j;
      const float priority = rising_priority ? static_cast<float>(i) : 1.0f;
      EXPECT_EQ(cache_->acquire(*ds_, row[i], priority, Waiter{1, 1, i}, &j), kNoSlot);
    }
    cache_->dispatch();
    pump(row.size());
    std::vector<uint32_t> order;
    for (const Event& e : rec_.events) {
      order.push_back(e.w.index);
      expect_bytes(row[e.w.index], e.slot);
    }
    std::vector<uint32_t> sorted = order;
    std::sort(sorted.begin(), sorted.end());
    EXPECT_EQ(sorted, (std::vector<uint32_t>{0, 1, 2, 3, 4, 5, 6, 7})) << "every block once";
    return order;
  }

  TempDir dir_;
  std::string store_path_;
  Catalogue catalogue_;
  const Dataset* ds_ = nullptr;
  std::unique_ptr<Segment> segment_;
  std::unique_ptr<DiskTier> disk_;
  std::unique_ptr<WorkerPool> workers_;
  std::unique_ptr<Cache> cache_;
  std::unique_ptr<Reconstructor> ref_;
  Recorder rec_;
  uint32_t now_ = 1000;
};

TEST_F(CacheTest, RebuiltBlocksEqualDirectReconstructionAndHitAfterwards) {
  build(400, 2, 4);
  std::vector<NodeId> cut;
  for (int l = 0; l < 4; ++l) {
    auto v = level(l);
    cut.insert(cut.end(), v.begin(), v.end());
  }
  ASSERT_EQ(cut.size(), 293u);
  auto slots = get(cut);
  for (size_t i = 0; i < cut.size(); ++i) expect_bytes(cut[i], slots[i]);
  EXPECT_EQ(cache_->stats().misses, 293u);
  EXPECT_EQ(cache_->stats().reconstructed, 293u) << "each block rebuilt once";
  EXPECT_EQ(cache_->slots().pinned_slots(), 293u);
  release(slots);
  EXPECT_EQ(cache_->slots().pinned_slots(), 0u);
  // Everything is resident now: a second acquire answers at once.
  for (uint32_t i = 0; i < cut.size(); ++i) {
    JobRef j;
    uint32_t s = cache_->acquire(*ds_, cut[i], 1.0f, Waiter{1, 2, i}, &j);
    EXPECT_EQ(s, slots[i]);
  }
  EXPECT_EQ(cache_->stats().ram_hits, 293u);
}

TEST_F(CacheTest, AncestorsAreBuiltOnceAndCached) {
  build(64, 2, 4);
  NodeId leaf = level(3)[77];
  auto s = get({leaf});
  expect_bytes(leaf, s[0]);
  EXPECT_EQ(cache_->stats().reconstructed, 4u) << "root, L1, L2 and the leaf";
  EXPECT_EQ(cache_->stats().misses, 1u) << "only the client's block counts as a miss";
  const Layout& L = ds_->store->layout();
  for (NodeId p = L.parent(leaf);; p = L.parent(p)) {
    JobRef j;
    EXPECT_NE(cache_->acquire(*ds_, p, 1.0f, Waiter{1, 9, 0}, &j), kNoSlot)
        << p.ToString() << " resident";
    if (p.level() == 0) break;
  }
  // A sibling now needs one rebuild only.
  NodeId kids[8];
  int k = L.children(L.parent(leaf), kids);
  NodeId sib = kids[0] == leaf ? kids[1] : kids[0];
  ASSERT_GT(k, 1);
  auto s2 = get({sib}, 3);
  expect_bytes(sib, s2[0]);
  EXPECT_EQ(cache_->stats().reconstructed, 5u);
}

TEST_F(CacheTest, ConcurrentRequestsForOneBlockCoalesce) {
  build(64, 2, 4);
  NodeId leaf = level(3)[5];
  JobRef a, b;
  EXPECT_EQ(cache_->acquire(*ds_, leaf, 0.5f, Waiter{1, 1, 0}, &a), kNoSlot);
  EXPECT_EQ(cache_->acquire(*ds_, leaf, 0.9f, Waiter{2, 1, 0}, &b), kNoSlot);
  EXPECT_EQ(a.id, b.id);
  cache_->dispatch();
  pump(2);
  EXPECT_EQ(rec_.events[0].slot, rec_.events[1].slot);
  EXPECT_EQ(cache_->stats().coalesced, 1u);
  EXPECT_EQ(cache_->stats().reconstructed, 4u);
  EXPECT_EQ(cache_->slots().slot(rec_.events[0].slot).pins, 2u) << "one pin per waiter";
}

TEST_F(CacheTest, MissingBlocksAreBuiltInPriorityOrder) {
  build(400, 1, 1);
  auto warm = get(level(2));  // the parents of every leaf
  release(warm);
  drain();
  rec_.events.clear();
  auto leaves = level(3);
  std::vector<NodeId> cut(leaves.begin(), leaves.begin() + 40);
  // Priority rises with the index: the daemon must build them back to front.
  for (uint32_t i = 0; i < cut.size(); ++i) {
    JobRef j;
    ASSERT_EQ(cache_->acquire(*ds_, cut[i], static_cast<float>(i), Waiter{1, 1, i}, &j), kNoSlot);
  }
  cache_->dispatch();
  pump(cut.size());
  for (size_t e = 0; e < rec_.events.size(); ++e) {
    EXPECT_EQ(rec_.events[e].w.index, cut.size() - 1 - e) << "completion " << e;
  }
}

// With spread on, jobs of equal priority next to a running one wait for one further on:
// one worker and two orders in flight run the row's blocks x = 0 then x = 3 (x = 1 and 2
// are within two blocks of 0), and every block still arrives, with the right bytes.
TEST_F(CacheTest, EqualPriorityJobsAreSpreadOut) {
  const std::vector<uint32_t> order = row_order(/*spread=*/true);
  EXPECT_EQ(order.at(0), 0u);
  EXPECT_EQ(order.at(1), 3u);
}

TEST_F(CacheTest, EqualPriorityJobsRunInOrderWithoutSpread) {
  const std::vector<uint32_t> order = row_order(/*spread=*/false);
  EXPECT_EQ(order.at(0), 0u);
  EXPECT_EQ(order.at(1), 1u);
}

// Spreading never reorders priorities: distinct priorities still build back to front.
TEST_F(CacheTest, SpreadKeepsPriorityOrder) {
  EXPECT_EQ(row_order(/*spread=*/true, /*rising_priority=*/true),
            (std::vector<uint32_t>{7, 6, 5, 4, 3, 2, 1, 0}));
}

TEST_F(CacheTest, ForgottenJobsAreCancelledBeforeTheyRun) {
  build(400, 1, 1);
  auto warm = get(level(2));
  release(warm);
  drain();
  rec_.events.clear();
  const uint64_t before = cache_->stats().reconstructed;
  auto leaves = level(3);
  std::vector<JobRef> jobs;
  for (uint32_t i = 0; i < 60; ++i) {
    JobRef j;
    ASSERT_EQ(cache_->acquire(*ds_, leaves[i], 1.0f, Waiter{1, 1, i}, &j), kNoSlot);
    jobs.push_back(j);
  }
  cache_->dispatch();  // one starts
  for (JobRef j : jobs) cache_->forget(j);  // the viewer moved on
  rec_.want = false;
  drain();
  EXPECT_GE(cache_->stats().cancelled, 58u);
  EXPECT_LE(cache_->stats().reconstructed - before, 2u) << "only what had started";
  EXPECT_EQ(cache_->slots().pinned_slots(), 0u);
}

TEST_F(CacheTest, EvictedBlocksSpillAndComeBackChecked) {
  build(24, 2, 4, 400);
  auto leaves = level(3);
  // Visit 120 leaves, 8 at a time, so that most are evicted (and spilled) on the way.
  for (size_t at = 0; at < 120; at += 8) {
    std::vector<NodeId> cut(leaves.begin() + at, leaves.begin() + at + 8);
    auto s = get(cut, static_cast<uint32_t>(10 + at));
    release(s);
  }
  drain();
  EXPECT_GT(cache_->slots().evictions(), 90u);
  EXPECT_GT(cache_->stats().spilled, 90u);
  EXPECT_EQ(disk_->valid_count(), cache_->stats().spilled);
  // Leaf 0 left RAM long ago: it comes back from the disk tier, bit-exact.
  const uint64_t rebuilt = cache_->stats().reconstructed;
  auto s = get({leaves[0]}, 500);
  expect_bytes(leaves[0], s[0]);
  EXPECT_EQ(cache_->stats().disk_hits, 1u);
  EXPECT_EQ(cache_->stats().reconstructed, rebuilt) << "read back, not rebuilt";
  release(s);

  // A flipped bit in a spilled copy: detected, dropped, rebuilt — never served.
  uint32_t d = disk_->find(ds_->fingerprint, leaves[1]);
  ASSERT_NE(d, kNoSlot);
  {
    int fd = ::open((dir_ / "spill/blocks.dat").c_str(), O_RDWR);
    ASSERT_GE(fd, 0);
    uint8_t b;
    off_t off = static_cast<off_t>(disk_->slot_offset(d) + sizeof(DiskSlotHeader) + 4000);
    ASSERT_EQ(::pread(fd, &b, 1, off), 1);
    b ^= 0x10;
    ASSERT_EQ(::pwrite(fd, &b, 1, off), 1);
    ::close(fd);
  }
  auto s2 = get({leaves[1]}, 501);
  expect_bytes(leaves[1], s2[0]);
  EXPECT_EQ(cache_->stats().disk_corrupt, 1u);
  EXPECT_EQ(disk_->find(ds_->fingerprint, leaves[1]), kNoSlot);
  EXPECT_EQ(cache_->stats().reconstructed, rebuilt + 1);
}

TEST_F(CacheTest, PrefetchFillsOnlyFreeOrColdSlots) {
  build(32, 2, 4);
  const Layout& L = ds_->store->layout();
  auto l2 = level(2);
  std::vector<NodeId> visited(l2.begin(), l2.begin() + 3);
  ASSERT_EQ(L.parent(visited[0]), L.parent(visited[2])) << "one L1 parent";
  auto s = get(visited);
  release(s);
  drain();
  ASSERT_EQ(cache_->slots().ready_slots(), 5u) << "root, one L1, three L2";
  std::vector<NodeId> kids;
  for (NodeId v : visited) {
    NodeId k[8];
    int n = L.children(v, k);
    kids.insert(kids.end(), k, k + n);
  }
  EXPECT_EQ(cache_->prefetch(*ds_, kids, 100), 24);
  drain();
  EXPECT_EQ(cache_->stats().prefetched, 24u);
  EXPECT_EQ(cache_->slots().free_slots(), 3u);
  // 8 more candidates (the other L2 children of the L1, the other L1 children of the root)
  // for 3 free slots: prefetch takes the free ones and evicts nothing.
  std::vector<NodeId> more;
  for (NodeId p : {L.parent(visited[0]), L.root()}) {
    NodeId k[8];
    int n = L.children(p, k);
    for (int i = 0; i < n; ++i) {
      if (cache_->slots().find(BlockKey{0, k[i]}) == kNoSlot) more.push_back(k[i]);
    }
  }
  ASSERT_EQ(more.size(), 8u);
  cache_->prefetch(*ds_, more, 100);
  drain();
  EXPECT_EQ(cache_->stats().prefetched, 27u);
  EXPECT_EQ(cache_->slots().evictions(), 0u) << "neither visited nor prefetched blocks evicted";
  for (NodeId v : visited) EXPECT_NE(cache_->slots().find(BlockKey{0, v}), kNoSlot);
  for (NodeId k : kids) EXPECT_NE(cache_->slots().find(BlockKey{0, k}), kNoSlot);
}

// A viewer asking for a block that is queued as a prefetch gets it, even where a prefetch
// alone would have been dropped for want of a cold slot.
TEST_F(CacheTest, AViewerJoiningAPrefetchIsServed) {
  build(32, 1, 1);
  const Layout& L = ds_->store->layout();
  auto l2 = level(2);
  std::vector<NodeId> visited(l2.begin(), l2.begin() + 3);
  release(get(visited));
  drain();
  std::vector<NodeId> kids;
  for (NodeId v : visited) {
    NodeId k[8];
    int n = L.children(v, k);
    kids.insert(kids.end(), k, k + n);
  }
  release(get(std::vector<NodeId>(kids.begin(), kids.begin() + 20), 2));  // 5 + 20 visited
  drain();
  ASSERT_EQ(cache_->slots().free_slots(), 7u);
  std::vector<NodeId> more(kids.begin() + 20, kids.end());  // 4 more leaves
  for (NodeId p : {L.parent(visited[0]), L.root()}) {
    NodeId k[8];
    int n = L.children(p, k);
    for (int i = 0; i < n; ++i) {
      if (cache_->slots().find(BlockKey{0, k[i]}) == kNoSlot) more.push_back(k[i]);
    }
  }
  ASSERT_EQ(more.size(), 12u);
  rec_.events.clear();
  EXPECT_EQ(cache_->prefetch(*ds_, more, 100), 12);  // one starts, 11 queued
  // The last one would find no free or cold slot as a prefetch; a viewer wants it now.
  JobRef j;
  ASSERT_EQ(cache_->acquire(*ds_, more.back(), 1.0f, Waiter{1, 9, 0}, &j), kNoSlot);
  cache_->dispatch();
  pump(1);
  drain();
  ASSERT_EQ(rec_.events.size(), 1u);
  EXPECT_TRUE(rec_.events[0].status.ok());
  expect_bytes(more.back(), rec_.events[0].slot);
  EXPECT_EQ(cache_->stats().prefetched, 6u) << "7 free slots, one of them the viewer's";
  EXPECT_EQ(cache_->stats().misses, 3u + 20u + 1u);
}

}  // namespace
}  // namespace voltree::daemon
