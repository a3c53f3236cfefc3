// connect_or_local: the daemon's source when a daemon serves the store, the local one
// otherwise — and both hand out the same voxels, with the same geometry.
#include "client/block_source_factory.h"

#include <gtest/gtest.h>

#include <cstring>

#include "client/daemon_block_source.h"
#include "integration/daemon_harness.h"

namespace voltree::client {
namespace {

using namespace testing_daemon;

std::vector<NodeId> some_nodes(const Layout& L) {
  std::vector<NodeId> v = {L.root()};
  auto l2 = L.level_nodes(2);
  v.insert(v.end(), l2.begin(), l2.begin() + 6);
  auto l3 = L.level_nodes(3);
  v.insert(v.end(), l3.end() - 5, l3.end());  // the volume's far corner (clamped edges)
  return v;
}

TEST(BlockSourceFactory, DaemonWhenServedLocalOtherwiseSameBytes) {
  const std::string store_path = ct_store(32);
  ASSERT_FALSE(store_path.empty());
  TempDir dir;
  const std::string nowhere = dir / "nobody.sock";

  // A named socket with nobody behind it is an error (a mistyped --socket), not a fallback.
  auto refused = connect_or_local(store_path, nowhere);
  ASSERT_FALSE(refused.ok());
  EXPECT_TRUE(refused.status().code() == Status::Code::kUnavailable) << refused.status().ToString();
  EXPECT_NE(refused.status().ToString().find(nowhere), std::string::npos);

  // The default socket falls back: point it at an empty runtime dir.
  ::unsetenv("VOLTREE_SOCKET");
  const char* old_xdg = std::getenv("XDG_RUNTIME_DIR");
  const std::string saved = old_xdg ? old_xdg : "";
  ::setenv("XDG_RUNTIME_DIR", dir.path().c_str(), 1);
  auto local = connect_or_local(store_path);
  if (old_xdg) ::setenv("XDG_RUNTIME_DIR", saved.c_str(), 1); else ::unsetenv("XDG_RUNTIME_DIR");
  ASSERT_TRUE(local.ok()) << local.status().ToString();
  EXPECT_STREQ((*local)->kind(), "local");
  EXPECT_NE(describe_source(**local, "").find("local"), std::string::npos);

  auto store = Store::Open(store_path);
  ASSERT_TRUE(store.ok());
  const auto cut = some_nodes((*store)->layout());

  // No apron cache in the daemon: each apron is copied from neighbours rebuilt afresh,
  // by two workers at once, and must come out as the local source's (64 MiB cache) do.
  DaemonProcess d(dir, {"--mem", "64M", "--disk", "0", "--apron-cache", "0", "--workers", "2", store_path});
  ASSERT_TRUE(d.wait_ready());
  auto viad = connect_or_local(store_path, d.socket());
  ASSERT_TRUE(viad.ok());
  EXPECT_STREQ((*viad)->kind(), "daemon");
  auto viad2 = connect_or_local(**store, d.socket());
  ASSERT_TRUE(viad2.ok());
  EXPECT_STREQ((*viad2)->kind(), "daemon");
  EXPECT_EQ(describe_source(**viad2, d.socket()), "voltreed at " + d.socket());

  auto a = (*local)->acquire(cut);
  auto b = (*viad)->acquire(cut);
  ASSERT_TRUE(a.ok() && b.ok());
  ASSERT_TRUE((*b)->wait_all(std::chrono::seconds(30)).ok());
  ASSERT_EQ((*a)->ready().size(), cut.size());
  ASSERT_EQ((*b)->ready().size(), cut.size());
  EXPECT_EQ((*b)->pending(), 0u);
  std::map<uint64_t, const BlockView*> by_id;
  for (const auto& v : (*b)->ready()) by_id[v.id.raw()] = &v;
  const size_t bytes = 34 * 34 * 34 * 2;
  for (const BlockView& va : (*a)->ready()) {
    const BlockView* vb = by_id[va.id.raw()];
    ASSERT_NE(vb, nullptr);
    EXPECT_EQ(va.dtype, vb->dtype);
    EXPECT_EQ(va.dims, vb->dims);
    EXPECT_EQ(va.level, vb->level);
    EXPECT_EQ(va.world_box.lo, vb->world_box.lo);
    EXPECT_EQ(va.world_box.hi, vb->world_box.hi);
    EXPECT_EQ(0, std::memcmp(va.voxels, vb->voxels, bytes)) << va.id.ToString();
  }

  // Ids that are not nodes: refused before anything is sent.
  auto bad = (*viad)->acquire({NodeId::Make(3, 500, 0, 0)});
  EXPECT_TRUE(bad.status().IsInvalidArgument()) << bad.status().ToString();
  EXPECT_TRUE(d.running());
}

// On a socket the user named, a daemon that does not serve the store is an error that says
// so; on the default socket it means the local source.
TEST(BlockSourceFactory, ADaemonThatDoesNotServeTheStore) {
  const std::string a = ct_store(32), b = ct_store(16);
  ASSERT_FALSE(a.empty() || b.empty());
  TempDir dir;
  DaemonProcess d(dir, {"--mem", "64M", "--disk", "0", a});
  ASSERT_TRUE(d.wait_ready());
  auto src = connect_or_local(b, d.socket());
  ASSERT_FALSE(src.ok());
  EXPECT_TRUE(src.status().code() == Status::Code::kUnavailable) << src.status().ToString();
  EXPECT_NE(src.status().ToString().find("does not serve"), std::string::npos);

  // The same daemon as the default one (XDG_RUNTIME_DIR/voltree/voltreed.sock).
  TempDir runtime;
  ::mkdir((runtime / "voltree").c_str(), 0700);
  ASSERT_EQ(::symlink(d.socket().c_str(), (runtime / "voltree/voltreed.sock").c_str()), 0);
  const char* old_xdg = std::getenv("XDG_RUNTIME_DIR");
  const std::string saved = old_xdg ? old_xdg : "";
  ::unsetenv("VOLTREE_SOCKET");
  ::setenv("XDG_RUNTIME_DIR", runtime.path().c_str(), 1);
  auto fallback = connect_or_local(b);
  auto missing = connect_or_local(dir / "missing.voltree");
  if (old_xdg) ::setenv("XDG_RUNTIME_DIR", saved.c_str(), 1); else ::unsetenv("XDG_RUNTIME_DIR");
  ASSERT_TRUE(fallback.ok()) << fallback.status().ToString();
  EXPECT_STREQ((*fallback)->kind(), "local");
  EXPECT_FALSE(missing.ok()) << "neither served nor openable";
}

TEST(BlockSourceFactory, LeasesPinAndReleaseThroughTheDaemon) {
  const std::string store_path = ct_store(32);
  ASSERT_FALSE(store_path.empty());
  TempDir dir;
  // No apron cache in the daemon: each apron is copied from neighbours rebuilt afresh,
  // by two workers at once, and must come out as the local source's (64 MiB cache) do.
  DaemonProcess d(dir, {"--mem", "64M", "--disk", "0", "--apron-cache", "0", "--workers", "2", store_path});
  ASSERT_TRUE(d.wait_ready());
  auto c = Client::Connect(d.socket());
  ASSERT_TRUE(c.ok());
  auto src = DaemonBlockSource::Open(*c, store_path);
  ASSERT_TRUE(src.ok());
  Layout L((*src)->dataset().dims, (*src)->dataset().block);
  {
    auto lease = (*src)->acquire(L.level_nodes(2));
    ASSERT_TRUE(lease.ok());
    EXPECT_EQ((*lease)->ready().size() + (*lease)->pending(), 32u);
    ASSERT_TRUE((*lease)->wait_all(std::chrono::seconds(30)).ok());
    EXPECT_EQ(stat(**c, "pinned_blocks"), 32u);
    EXPECT_EQ(stat(**c, "leases"), 1u);
    size_t polled = 0;
    auto p = (*lease)->poll();
    ASSERT_TRUE(p.ok());
    polled = *p;
    EXPECT_EQ(polled, 0u) << "nothing left to take in";
  }
  EXPECT_EQ(wait_stat(**c, "leases", [](uint64_t v) { return v == 0; }), 0u);
  EXPECT_EQ(stat(**c, "pinned_blocks"), 0u) << "destroying the lease released its pins";
  EXPECT_EQ(stat(**c, "resident_blocks"), 37u) << "still cached: 32 + root + 4 L1";
}

}  // namespace
}  // namespace voltree::client
