// The disk tier through real daemons: spilled blocks survive a restart and come back
// bit-exact; a flipped bit in a spilled block is detected and the block rebuilt — never
// served; a clean SIGTERM shutdown removes the socket and the segment.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cstring>
#include <fstream>

#include "client/daemon_block_source.h"
#include "daemon/disk_tier.h"
#include "integration/daemon_harness.h"
#include "storage/reconstruct.h"
#include "storage/store.h"

namespace voltree {
namespace {

using namespace testing_daemon;

constexpr uint64_t kCtBlockBytes = 34 * 34 * 34 * 2;

class DiskTierDaemon : public ::testing::Test {
 protected:
  void SetUp() override {
    store_ = ct_store(32);
    ASSERT_FALSE(store_.empty());
    auto s = Store::Open(store_);
    ASSERT_TRUE(s.ok());
    local_ = std::move(s).value();
    rec_ = std::make_unique<Reconstructor>(*local_);
    leaves_ = local_->layout().level_nodes(3);
  }
  std::vector<std::string> args() {
    return {"--mem",       mem_for_slots(24, kCtBlockBytes),
            "--disk",      std::to_string(4096 + 400 * 81920),
            "--spill-dir", dir_ / "spill",
            "--workers",   "2",
            "--no-prefetch", store_};
  }
  // Acquires the cut through the daemon and checks every block against direct
  // reconstruction.
  void expect_exact(client::DaemonBlockSource& src, const std::vector<NodeId>& cut) {
    auto l = src.acquire(cut);
    ASSERT_TRUE(l.ok()) << l.status().ToString();
    ASSERT_TRUE((*l)->wait_all(std::chrono::seconds(30)).ok());
    ASSERT_EQ((*l)->ready().size(), cut.size());
    std::vector<uint8_t> want(rec_->block_bytes());
    for (const BlockView& v : (*l)->ready()) {
      ASSERT_TRUE(rec_->reconstruct(v.id, want.data()).ok());
      EXPECT_EQ(0, std::memcmp(v.voxels, want.data(), want.size())) << v.id.ToString();
    }
  }
  // Runs a daemon that visits every leaf (8 at a time) so that most are spilled, and
  // stops it cleanly. Returns the number of blocks on disk.
  uint64_t fill_disk_tier() {
    DaemonProcess d(dir_, args(), "first");
    EXPECT_TRUE(d.wait_ready());
    auto c = client::Client::Connect(d.socket());
    EXPECT_TRUE(c.ok());
    if (!c.ok()) return 0;
    auto src = client::DaemonBlockSource::Open(*c, store_);
    EXPECT_TRUE(src.ok());
    for (size_t at = 0; at < leaves_.size(); at += 8) {
      auto l = (*src)->acquire({leaves_.begin() + at, leaves_.begin() + at + 8});
      EXPECT_TRUE(l.ok() && (*l)->wait_all(std::chrono::seconds(30)).ok());
    }
    const uint64_t spilled = stat(**c, "spilled_blocks");
    const uint64_t on_disk = stat(**c, "disk_blocks");
    EXPECT_GT(spilled, 200u);
    EXPECT_EQ(on_disk, spilled);
    const std::string segment = "/dev/shm" + client::wire::segment_name(::geteuid(), d.pid());
    EXPECT_TRUE(std::filesystem::exists(segment));
    src->reset();
    c->reset();
    EXPECT_EQ(d.stop(), 0) << d.log();
    EXPECT_FALSE(std::filesystem::exists(segment)) << "clean shutdown unlinks the segment";
    EXPECT_FALSE(std::filesystem::exists(d.socket())) << "and removes the socket";
    EXPECT_NE(d.log().find("stopped"), std::string::npos);
    return on_disk;
  }

  TempDir dir_;
  std::string store_;
  std::unique_ptr<Store> local_;
  std::unique_ptr<Reconstructor> rec_;
  std::vector<NodeId> leaves_;
};

TEST_F(DiskTierDaemon, ARestartKeepsTheDiskTier) {
  const uint64_t on_disk = fill_disk_tier();
  DaemonProcess d(dir_, args(), "second");
  ASSERT_TRUE(d.wait_ready());
  auto c = client::Client::Connect(d.socket());
  ASSERT_TRUE(c.ok());
  EXPECT_EQ(stat(**c, "disk_blocks"), on_disk) << d.log();
  EXPECT_EQ(stat(**c, "resident_blocks"), 0u);
  auto src = client::DaemonBlockSource::Open(*c, store_);
  ASSERT_TRUE(src.ok());
  // The first leaves were evicted early: all on disk.
  expect_exact(**src, {leaves_.begin(), leaves_.begin() + 8});
  EXPECT_EQ(stat(**c, "disk_hits"), 8u);
  EXPECT_EQ(stat(**c, "misses"), 0u);
  EXPECT_EQ(stat(**c, "reconstructed_blocks"), 0u) << "read back, nothing rebuilt";
}

TEST_F(DiskTierDaemon, AFlippedBitInTheDiskTierIsNeverServed) {
  fill_disk_tier();
  // Find leaf 3's copy in blocks.dat and flip one payload bit.
  const std::string file = dir_ / "spill/blocks.dat";
  int fd = ::open(file.c_str(), O_RDWR);
  ASSERT_GE(fd, 0);
  daemon::DiskFileHeader fh;
  ASSERT_EQ(::pread(fd, &fh, sizeof(fh), 0), static_cast<ssize_t>(sizeof(fh)));
  bool flipped = false;
  for (uint64_t i = 0; i < fh.slot_count && !flipped; ++i) {
    daemon::DiskSlotHeader sh;
    off_t at = static_cast<off_t>(daemon::kDiskHeaderBytes + i * fh.stride);
    if (::pread(fd, &sh, sizeof(sh), at) != static_cast<ssize_t>(sizeof(sh))) break;
    if (sh.magic != daemon::kDiskSlotMagic || sh.node != leaves_[3].raw()) continue;
    uint8_t b;
    off_t p = at + static_cast<off_t>(sizeof(sh) + 31337);
    ASSERT_EQ(::pread(fd, &b, 1, p), 1);
    b ^= 0x04;
    ASSERT_EQ(::pwrite(fd, &b, 1, p), 1);
    flipped = true;
  }
  ::close(fd);
  ASSERT_TRUE(flipped) << "leaf 3 was not on disk";

  DaemonProcess d(dir_, args(), "second");
  ASSERT_TRUE(d.wait_ready());
  auto c = client::Client::Connect(d.socket());
  ASSERT_TRUE(c.ok());
  auto src = client::DaemonBlockSource::Open(*c, store_);
  ASSERT_TRUE(src.ok());
  expect_exact(**src, {leaves_.begin(), leaves_.begin() + 8});
  EXPECT_EQ(stat(**c, "disk_corrupt"), 1u);
  EXPECT_EQ(stat(**c, "disk_hits"), 7u);
  EXPECT_EQ(stat(**c, "misses"), 1u) << "the bad copy was rebuilt from the store";
  EXPECT_NE(d.log().find("checksum"), std::string::npos) << d.log();
}

// A tmpfs of 1 MiB, mounted for the test (root only) and unmounted after it.
class TinyDisk {
 public:
  explicit TinyDisk(const std::string& dir) : dir_(dir) {
    std::filesystem::create_directories(dir);
    mounted_ = ::geteuid() == 0 &&
               run("mount -t tmpfs -o size=1m,mode=0700 tmpfs " + dir + " 2>/dev/null") == 0;
  }
  ~TinyDisk() {
    if (mounted_) run("umount " + dir_ + " 2>/dev/null");
  }
  bool mounted() const { return mounted_; }

 private:
  std::string dir_;
  bool mounted_ = false;
};

TEST_F(DiskTierDaemon, ADiskThatFillsUpStopsSpillingAndServingGoesOn) {
  TinyDisk tiny(dir_ / "spill");
  if (!tiny.mounted()) {
    GTEST_SKIP() << "needs root and mount(8) for a 1 MiB tmpfs; the same path is covered "
                    "in-process by DiskTier.AWriteErrorStopsSpillingAndReadsGoOn";
  }
  // --disk says 12 blocks, which the 1 MiB file system holds when the daemon starts (a
  // larger one is refused then: DiskTier.ATierLargerThanTheFreeSpaceIsRefused); then
  // another file takes half of it, and the disk fills up under the daemon.
  std::vector<std::string> a = args();
  a[3] = std::to_string(4096 + 12 * 81920);
  DaemonProcess d(dir_, a, "tiny");
  ASSERT_TRUE(d.wait_ready());
  ASSERT_EQ(d.log().find("running without one"), std::string::npos) << d.log();
  { std::ofstream(dir_ / "spill/filler", std::ios::binary) << std::string(6 * 81920, 'x'); }
  auto c = client::Client::Connect(d.socket());
  ASSERT_TRUE(c.ok());
  auto src = client::DaemonBlockSource::Open(*c, store_);
  ASSERT_TRUE(src.ok());
  for (size_t at = 0; at < 96; at += 8) {
    auto l = (*src)->acquire({leaves_.begin() + at, leaves_.begin() + at + 8});
    ASSERT_TRUE(l.ok() && (*l)->wait_all(std::chrono::seconds(30)).ok());
  }
  EXPECT_EQ(stat(**c, "spilling"), 0u) << "spilling stopped";
  EXPECT_GE(stat(**c, "disk_errors"), 1u);
  EXPECT_GT(stat(**c, "spilled_blocks"), 0u) << "what fitted was spilled";
  EXPECT_LT(stat(**c, "spilled_blocks"), 14u);
  EXPECT_NE(d.log().find("spilling is off"), std::string::npos) << d.log();
  // Serving goes on: everything still comes back right, from disk, RAM or the store.
  expect_exact(**src, {leaves_.begin(), leaves_.begin() + 8});
  expect_exact(**src, {leaves_.begin() + 40, leaves_.begin() + 48});
  EXPECT_GT(stat(**c, "disk_hits"), 0u);
  EXPECT_EQ(d.stop(), 0);
}

}  // namespace
}  // namespace voltree
