// A tool's block source survives its daemon (client/reconnecting_source.h): after voltreed
// is killed and started again on the same socket, the next acquire reconnects, a lease
// whose connection broke acquires its cut again, and the views handed out before stay
// readable; without a daemon, a named socket is Unavailable and the default one falls
// back to local reconstruction.
#include <gtest/gtest.h>

#include <cstdlib>
#include <cstring>

#include "client/block_source_factory.h"
#include "integration/daemon_harness.h"
#include "storage/store.h"

namespace voltree {
namespace {

using namespace testing_daemon;

// Kills the daemon with SIGKILL (no goodbye on its connections) and removes its segment.
void kill_daemon(DaemonProcess& d) {
  const pid_t pid = d.pid();
  ::kill(pid, SIGKILL);
  while (d.running()) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  std::string seg = "/dev/shm" + client::wire::segment_name(::geteuid(), pid);
  ::unlink(seg.c_str());
}

std::vector<std::string> daemon_args(const std::string& store) { return {"--mem", "64M", "--disk", "0", store}; }

uint64_t sum_of(const BlockView& v) {
  const auto* p = static_cast<const uint8_t*>(v.voxels);
  uint64_t s = 0;
  for (int64_t i = 0; i < v.dims.count() * 2; ++i) s = s * 31 + p[i];  // i16 voxels
  return s;
}

// The voxels of `cut` as the local source rebuilds them, by node.
std::map<uint64_t, uint64_t> local_sums(const Store& store, const std::vector<NodeId>& cut) {
  auto src = make_local_block_source(store, size_t{64} << 20);
  auto lease = src->acquire(cut);
  EXPECT_TRUE(lease.ok());
  std::map<uint64_t, uint64_t> sums;
  if (!lease.ok()) return sums;
  EXPECT_TRUE((*lease)->wait_all(std::chrono::seconds(60)).ok());
  for (const BlockView& v : (*lease)->ready()) sums[v.id.raw()] = sum_of(v);
  return sums;
}

class Reconnect : public ::testing::Test {
 protected:
  void SetUp() override {
    path_ = ct_store(32);
    ASSERT_FALSE(path_.empty());
    auto s = Store::Open(path_);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    store_ = std::move(s).value();
    daemon_ = std::make_unique<DaemonProcess>(dir_, daemon_args(path_));
    ASSERT_TRUE(daemon_->wait_ready());
  }
  void TearDown() override { ::unsetenv("VOLTREE_SOCKET"); }

  std::vector<NodeId> level(int l) const { return store_->layout().level_nodes(l); }

  std::string path_;
  std::unique_ptr<Store> store_;
  TempDir dir_;
  std::unique_ptr<DaemonProcess> daemon_;
};

TEST_F(Reconnect, ADaemonStartedAgainOnTheSameSocketIsReconnected) {
  auto src = client::connect_or_local(*store_, daemon_->socket());
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  ASSERT_STREQ((*src)->kind(), "daemon");
  auto before = (*src)->acquire(level(1));
  ASSERT_TRUE(before.ok()) << before.status().ToString();
  ASSERT_TRUE((*before)->wait_all(std::chrono::seconds(60)).ok());
  std::map<uint64_t, uint64_t> seen;
  for (const BlockView& v : (*before)->ready()) seen[v.id.raw()] = sum_of(v);

  kill_daemon(*daemon_);
  daemon_ = std::make_unique<DaemonProcess>(dir_, daemon_args(path_));  // the same socket
  ASSERT_TRUE(daemon_->wait_ready());

  // A new cut: the source reconnects and the new daemon rebuilds it.
  auto after = (*src)->acquire(level(2));
  ASSERT_TRUE(after.ok()) << after.status().ToString();
  ASSERT_TRUE((*after)->wait_all(std::chrono::seconds(60)).ok());
  EXPECT_STREQ((*src)->kind(), "daemon");
  EXPECT_EQ(client::describe_source(**src, daemon_->socket()), "voltreed at " + daemon_->socket() + " (reconnected 1 time)");
  EXPECT_EQ((*after)->ready().size(), level(2).size());
  EXPECT_EQ(local_sums(*store_, level(2)).size(), level(2).size());
  for (const BlockView& v : (*after)->ready()) EXPECT_EQ(sum_of(v), local_sums(*store_, {v.id})[v.id.raw()]);
  auto c = client::Client::Connect(daemon_->socket());
  ASSERT_TRUE(c.ok());
  EXPECT_GE(stat(**c, "misses"), level(2).size()) << "the new daemon served the cut";

  // The lease from before still reads what it read; polled, it acquires its cut again.
  for (const BlockView& v : (*before)->ready()) EXPECT_EQ(sum_of(v), seen[v.id.raw()]);
  ASSERT_TRUE((*before)->poll().ok());
  ASSERT_TRUE((*before)->wait_all(std::chrono::seconds(60)).ok());
  EXPECT_EQ((*before)->ready().size(), level(1).size());
}

TEST_F(Reconnect, ALeasePendingWhenTheDaemonDiesCompletesOnTheNextOne) {
  auto src = client::connect_or_local(*store_, daemon_->socket());
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  const std::vector<NodeId> leaves = level(store_->layout().leaf_level());
  auto lease = (*src)->acquire(leaves);
  ASSERT_TRUE(lease.ok()) << lease.status().ToString();
  kill_daemon(*daemon_);
  daemon_ = std::make_unique<DaemonProcess>(dir_, daemon_args(path_));
  ASSERT_TRUE(daemon_->wait_ready());
  Status s = (*lease)->wait_all(std::chrono::seconds(120));
  ASSERT_TRUE(s.ok()) << s.ToString();
  ASSERT_EQ((*lease)->ready().size(), leaves.size());
  const auto expected = local_sums(*store_, leaves);
  size_t differ = 0;
  for (const BlockView& v : (*lease)->ready()) differ += sum_of(v) != expected.at(v.id.raw());
  EXPECT_EQ(differ, 0u);
}

TEST_F(Reconnect, ANamedSocketWithNoDaemonAgainIsUnavailable) {
  auto src = client::connect_or_local(*store_, daemon_->socket());
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  kill_daemon(*daemon_);
  auto lease = (*src)->acquire(level(1));
  ASSERT_FALSE(lease.ok());
  EXPECT_EQ(lease.status().code(), Status::Code::kUnavailable);
  EXPECT_NE(lease.status().message().find("broke"), std::string::npos) << lease.status().ToString();
}

TEST_F(Reconnect, TheDefaultSocketFallsBackToLocalReconstruction) {
  ::setenv("VOLTREE_SOCKET", daemon_->socket().c_str(), 1);
  auto src = client::connect_or_local(*store_, "");
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  ASSERT_STREQ((*src)->kind(), "daemon");
  EXPECT_EQ(client::describe_source(**src, ""), "voltreed at " + daemon_->socket());
  kill_daemon(*daemon_);
  auto lease = (*src)->acquire(level(2));
  ASSERT_TRUE(lease.ok()) << lease.status().ToString();
  EXPECT_STREQ((*src)->kind(), "local");
  // What render and view print: not "no voltreed serves the store", since one did.
  EXPECT_EQ(client::describe_source(**src, ""), "local reconstruction since voltreed at " + daemon_->socket() +
                                                    " went away");
  ASSERT_TRUE((*lease)->wait_all(std::chrono::seconds(60)).ok());
  EXPECT_EQ((*lease)->ready().size(), level(2).size());
}

}  // namespace
}  // namespace voltree
