// The RAM tier's eviction through a real daemon: the least visited blocks go first, a hot
// set survives fly-throughs that LRU would let flush it, and with ageing a hot set that
// nobody visits any more does not stay.
#include <gtest/gtest.h>

#include <algorithm>
#include <thread>

#include "client/daemon_block_source.h"
#include "integration/daemon_harness.h"

namespace voltree {
namespace {

using namespace testing_daemon;

constexpr uint64_t kCtBlockBytes = 34 * 34 * 34 * 2;

class LfuEviction : public ::testing::Test {
 protected:
  void start(std::vector<std::string> extra) {
    store_ = ct_store(32);
    ASSERT_FALSE(store_.empty());
    std::vector<std::string> args = {"--mem", mem_for_slots(40, kCtBlockBytes), "--disk", "0",
                                     "--workers", "2", "--no-prefetch"};
    args.insert(args.end(), extra.begin(), extra.end());
    // The decay clock is the daemon's wall clock in periods (decay_seconds); a period
    // boundary inside a test that is not about decay would age its counts and fail it now
    // and then. A period of a year keeps such a test on one side of any boundary.
    if (std::find(extra.begin(), extra.end(), "--decay-seconds") == extra.end()) {
      args.insert(args.end(), {"--decay-seconds", "31536000"});
    }
    args.push_back(store_);
    d_ = std::make_unique<DaemonProcess>(dir_, args);
    ASSERT_TRUE(d_->wait_ready());
    auto c = client::Client::Connect(d_->socket());
    ASSERT_TRUE(c.ok());
    client_ = *c;
    ASSERT_EQ(stat(*client_, "slots"), 40u);
    auto src = client::DaemonBlockSource::Open(client_, store_);
    ASSERT_TRUE(src.ok());
    src_ = std::move(src).value();
    Layout L(src_->dataset().dims, src_->dataset().block);
    leaves_ = L.level_nodes(3);
  }
  // Acquires, waits, releases: one visit of each block.
  void visit(const std::vector<NodeId>& cut) {
    auto l = src_->acquire(cut);
    ASSERT_TRUE(l.ok()) << l.status().ToString();
    ASSERT_TRUE((*l)->wait_all(std::chrono::seconds(30)).ok());
  }
  // How many of the cut are resident right now (acquire answers them at once).
  size_t resident(const std::vector<NodeId>& cut) {
    auto l = src_->acquire(cut);
    EXPECT_TRUE(l.ok());
    return l.ok() ? (*l)->ready().size() : 0;
  }
  std::vector<NodeId> leaves(size_t from, size_t n) {
    return {leaves_.begin() + from, leaves_.begin() + from + n};
  }
  // A fly-through: 80 leaves seen once each, 4 at a time (twice the cache).
  void fly_through() {
    for (size_t at = 150; at < 230; at += 4) visit(leaves(at, 4));
  }

  TempDir dir_;
  std::string store_;
  std::unique_ptr<DaemonProcess> d_;
  std::shared_ptr<client::Client> client_;
  std::unique_ptr<client::DaemonBlockSource> src_;
  std::vector<NodeId> leaves_;
};

TEST_F(LfuEviction, TheLeastVisitedGoFirstAndAHotSetSurvivesFlyThroughs) {
  start({});
  const auto hot = leaves(0, 8);
  for (int i = 0; i < 10; ++i) visit(hot);  // 10 visits each, the oldest blocks of all
  const auto cold = leaves(100, 20);
  visit(cold);  // one visit each, more recent than the hot set
  fly_through();
  EXPECT_GT(stat(*client_, "evictions"), 60u);
  EXPECT_EQ(resident(hot), hot.size()) << "LRU would have evicted the hot set first";
  EXPECT_LE(resident(cold), 2u) << "the blocks visited once went";
}

TEST_F(LfuEviction, WithAgeingYesterdaysHotSetDoesNotStay) {
  start({"--decay-seconds", "1"});
  const auto hot = leaves(0, 8);
  for (int i = 0; i < 10; ++i) visit(hot);
  std::this_thread::sleep_for(std::chrono::milliseconds(3200));  // >= 3 decay periods idle
  fly_through();
  EXPECT_LE(resident(hot), 2u) << "an unvisited hot set decays below fresh blocks";
}

}  // namespace
}  // namespace voltree
