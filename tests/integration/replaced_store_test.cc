// A store replaced on disk while voltreed serves it (`voltree import ... -o SAME --force`):
// clients that open it afterwards get the new store's blocks, never the old ones; leases
// taken before stay valid; a client holding the old store open is refused the new blocks.
#include <gtest/gtest.h>

#include <cstring>
#include <fstream>
#include <vector>

#include "client/block_source_factory.h"
#include "client/daemon_block_source.h"
#include "integration/daemon_harness.h"
#include "storage/reconstruct.h"
#include "storage/store.h"

namespace voltree {
namespace {

using namespace testing_daemon;

constexpr int kSide = 40;

// A u8 volume of kSide³ where voxel (x, y, z) = f(x, y, z), written raw.
void write_raw(const std::string& path, int (*f)(int, int, int)) {
  std::vector<uint8_t> v(size_t{kSide} * kSide * kSide);
  size_t i = 0;
  for (int z = 0; z < kSide; ++z)
    for (int y = 0; y < kSide; ++y)
      for (int x = 0; x < kSide; ++x) v[i++] = static_cast<uint8_t>(f(x, y, z));
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(v.data()),
                                              static_cast<std::streamsize>(v.size()));
}

int import(const std::string& raw, const std::string& store, bool force) {
  return run(voltree_bin() + " import " + raw + " --dims 40x40x40 --type u8 --block 16 -o " +
             store + (force ? " --force" : "") + " >/dev/null 2>&1");
}

// The root block's bytes through the daemon, with the lease kept in *keep.
std::vector<uint8_t> root_via_daemon(const std::string& socket, const std::string& store,
                                     std::unique_ptr<Lease>* keep) {
  auto c = client::Client::Connect(socket, std::chrono::milliseconds(3000));
  EXPECT_TRUE(c.ok()) << c.status().ToString();
  if (!c.ok()) return {};
  auto src = client::DaemonBlockSource::Open(*c, store);
  EXPECT_TRUE(src.ok()) << src.status().ToString();
  if (!src.ok()) return {};
  auto l = (*src)->acquire({NodeId::Make(0, 0, 0, 0)});
  EXPECT_TRUE(l.ok()) << l.status().ToString();
  if (!l.ok() || !(*l)->wait_all(std::chrono::seconds(30)).ok()) return {};
  const BlockView& v = (*l)->ready().at(0);
  const auto* p = static_cast<const uint8_t*>(v.voxels);
  std::vector<uint8_t> bytes(p, p + static_cast<size_t>(v.dims.count()));
  *keep = std::move(*l);
  return bytes;
}

std::vector<uint8_t> root_reconstructed(const Store& store) {
  Reconstructor rec(store);
  std::vector<uint8_t> out(rec.block_bytes());
  EXPECT_TRUE(rec.reconstruct(NodeId::Make(0, 0, 0, 0), out.data()).ok());
  return out;
}

TEST(ReplacedStore, TheNewImportIsServedAndTheOldLeaseStaysValid) {
  TempDir dir;
  const std::string a = dir / "a.raw", b = dir / "b.raw", store = dir / "s.voltree";
  write_raw(a, [](int x, int y, int z) { return (x * 5 + y + z) % 256; });
  write_raw(b, [](int x, int y, int z) { return 255 - (x * 3 + y * 2 + z) % 200; });
  ASSERT_EQ(import(a, store, false), 0);

  DaemonProcess d(dir, {"--mem", "64M", "--disk", "0", store});
  ASSERT_TRUE(d.wait_ready());
  std::unique_ptr<Store> before;
  {
    auto s = Store::Open(store);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    before = std::move(*s);
  }
  std::unique_ptr<Lease> old_lease;
  const std::vector<uint8_t> old_root = root_via_daemon(d.socket(), store, &old_lease);
  ASSERT_EQ(old_root, root_reconstructed(*before));

  // Re-imported at the same path while served.
  ASSERT_EQ(import(b, store, true), 0);
  auto after = Store::Open(store);
  ASSERT_TRUE(after.ok()) << after.status().ToString();
  EXPECT_NE((*after)->fingerprint(), before->fingerprint());
  const std::vector<uint8_t> want = root_reconstructed(**after);
  ASSERT_NE(want, old_root) << "the two volumes must differ for the test to mean anything";

  std::unique_ptr<Lease> new_lease;
  EXPECT_EQ(root_via_daemon(d.socket(), store, &new_lease), want)
      << "voltreed served the store it opened at start, not the one now at the path";
  EXPECT_NE(d.log().find("changed on disk"), std::string::npos) << d.log();

  // The lease taken before the replacement still reads the old store's bytes.
  const BlockView& v = old_lease->ready().at(0);
  EXPECT_EQ(std::memcmp(v.voxels, old_root.data(), old_root.size()), 0);

  // A process that still has the old store open must not get the new store's blocks for
  // its old tables: on the named socket that is an error saying why.
  auto src = client::connect_or_local(*before, d.socket());
  ASSERT_FALSE(src.ok());
  EXPECT_NE(src.status().ToString().find("another version"), std::string::npos)
      << src.status().ToString();
  // With the new store open, the same call gets the daemon.
  auto fresh = client::connect_or_local(**after, d.socket());
  ASSERT_TRUE(fresh.ok()) << fresh.status().ToString();
  EXPECT_STREQ((*fresh)->kind(), "daemon");
  EXPECT_TRUE(d.running());
}

TEST(ReplacedStore, ARemovedStoreIsNotServed) {
  TempDir dir;
  const std::string a = dir / "a.raw", store = dir / "s.voltree";
  write_raw(a, [](int x, int y, int z) { return (x + y + z) % 256; });
  ASSERT_EQ(import(a, store, false), 0);
  DaemonProcess d(dir, {"--mem", "64M", "--disk", "0", store});
  ASSERT_TRUE(d.wait_ready());
  std::filesystem::remove_all(store);
  auto c = client::Client::Connect(d.socket(), std::chrono::milliseconds(3000));
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  auto src = client::DaemonBlockSource::Open(*c, store);
  ASSERT_FALSE(src.ok());
  EXPECT_EQ(src.status().code(), Status::Code::kNotFound) << src.status().ToString();
  EXPECT_NE(src.status().ToString().find("no longer there"), std::string::npos)
      << src.status().ToString();
  EXPECT_TRUE(d.running());
}

}  // namespace
}  // namespace voltree
