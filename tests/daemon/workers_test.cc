// The worker pool alone, over the real CT store: every completion is announced through the
// eventfd (the server sleeps on it: a completion posted without a readable eventfd would
// wait until something else woke the server), whatever the number of orders and workers,
// soon after it completes, and the blocks are the store's.
#include "daemon/workers.h"

#include <gtest/gtest.h>
#include <poll.h>

#include <cstring>
#include <vector>

#include "integration/daemon_harness.h"
#include "storage/reconstruct.h"

namespace voltree::daemon {
namespace {

class WorkerPoolTest : public ::testing::TestWithParam<int> {
 protected:
  void SetUp() override {
    const std::string store = testing_daemon::ct_store(32);
    ASSERT_FALSE(store.empty());
    ASSERT_TRUE(catalogue_.add(store).ok());
    ds_ = catalogue_.get(0);
    ref_ = std::make_unique<Reconstructor>(*ds_->store);
  }

  // Submits `n` rebuilds at once (the root, then nodes of level 1 and 2 by their chain) and
  // collects completions only when the eventfd says there are some: every one must come.
  void run_batch(WorkerPool& pool, int n) {
    std::vector<NodeId> nodes = {NodeId::Make(0, 0, 0, 0)};
    for (int l = 1; static_cast<int>(nodes.size()) < n; ++l) {
      for (NodeId id : ds_->store->layout().level_nodes(l)) {
        if (static_cast<int>(nodes.size()) == n) break;
        nodes.push_back(id);
      }
    }
    std::vector<std::vector<uint8_t>> out(n, std::vector<uint8_t>(ds_->block_bytes));
    for (int i = 0; i < n; ++i) {
      WorkOrder o;
      o.job = static_cast<uint32_t>(i);
      o.dataset = ds_;
      o.node = nodes[i];
      o.out = out[i].data();
      o.bytes = ds_->block_bytes;
      o.source = i == 0 ? WorkOrder::Source::kRoot : WorkOrder::Source::kChain;
      pool.submit(o);
    }
    std::vector<bool> seen(n, false);
    int got = 0;
    while (got < n) {
      pollfd p{pool.event_fd(), POLLIN, 0};
      // Not a speed bound: a rebuild takes well under a millisecond; 30 s means never.
      ASSERT_EQ(::poll(&p, 1, 30000), 1) << got << " of " << n << " completions announced";
      for (const Completion& c : pool.drain()) {
        ASSERT_LT(c.job, static_cast<uint32_t>(n));
        EXPECT_FALSE(seen[c.job]) << "job " << c.job << " completed twice";
        EXPECT_TRUE(c.status.ok()) << c.status.ToString();
        EXPECT_TRUE(c.rebuilt);
        seen[c.job] = true;
        ++got;
      }
    }
    for (int i = 0; i < n; ++i) {
      std::vector<uint8_t> want(ds_->block_bytes);
      ASSERT_TRUE(ref_->reconstruct(nodes[i], want.data()).ok());
      EXPECT_EQ(0, std::memcmp(out[i].data(), want.data(), want.size())) << nodes[i].ToString();
    }
  }

  std::vector<NodeId> all_nodes() const {
    std::vector<NodeId> nodes;
    const Layout& layout = ds_->store->layout();
    for (int l = 0; l < layout.levels(); ++l)
      for (NodeId id : layout.level_nodes(l)) nodes.push_back(id);
    return nodes;
  }

  Catalogue catalogue_;
  const Dataset* ds_ = nullptr;
  std::unique_ptr<Reconstructor> ref_;
};

TEST_P(WorkerPoolTest, EveryCompletionIsAnnouncedThroughTheEventfd) {
  WorkerPool pool(GetParam(), nullptr);
  // Batches of every size up to past the server's usual in-flight bound, one after the
  // other on the same pool (a batch starts with the eventfd drained and nothing pending).
  for (int n = 1; n <= 24; ++n) {
    SCOPED_TRACE("batch of " + std::to_string(n));
    run_batch(pool, n);
  }
}

INSTANTIATE_TEST_SUITE_P(Workers, WorkerPoolTest, ::testing::Values(1, 2, 3));

// Completions are announced together, but not held until the queue runs low: with 2,000
// orders queued at once (one worker, ~0.2 s of rebuilds), the first announcement comes
// within the pool's window (WorkerPool::kAnnounce, 200 us) and one more rebuild, long
// before the queue empties. A rule that announced only a queue running low would first
// wake the server with nearly all of them done.
TEST_F(WorkerPoolTest, CompletionsAreAnnouncedBeforeTheQueueRunsLow) {
  WorkerPool pool(1, nullptr);
  const std::vector<NodeId> nodes = all_nodes();
  constexpr int kOrders = 2000;
  // One worker writes the buffers one order after the other; later orders of a node
  // overwrite its buffer with the same bytes.
  std::vector<std::vector<uint8_t>> out(nodes.size(), std::vector<uint8_t>(ds_->block_bytes));
  for (int i = 0; i < kOrders; ++i) {
    WorkOrder o;
    o.job = static_cast<uint32_t>(i);
    o.dataset = ds_;
    o.node = nodes[i % nodes.size()];
    o.out = out[i % nodes.size()].data();
    o.bytes = ds_->block_bytes;
    o.source = WorkOrder::Source::kChain;
    pool.submit(o);
  }
  int got = 0, first = 0;
  while (got < kOrders) {
    pollfd p{pool.event_fd(), POLLIN, 0};
    ASSERT_EQ(::poll(&p, 1, 30000), 1) << got << " of " << kOrders << " completions announced";
    const int n = static_cast<int>(pool.drain().size());
    if (first == 0) first = n;
    got += n;
  }
  EXPECT_LT(first, kOrders / 2) << "the first announcement came with " << first << " of " << kOrders
                                << " orders done";
  for (size_t i = 0; i < nodes.size(); ++i) {
    std::vector<uint8_t> want(ds_->block_bytes);
    ASSERT_TRUE(ref_->reconstruct(nodes[i], want.data()).ok());
    EXPECT_EQ(0, std::memcmp(out[i].data(), want.data(), want.size())) << nodes[i].ToString();
  }
}

}  // namespace
}  // namespace voltree::daemon
