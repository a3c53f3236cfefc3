// The disk tier on real files: round trip, restart, checksums, LFU, write faults.
#include "daemon/disk_tier.h"

#include <fcntl.h>
#include <gtest/gtest.h>
#include <sys/statvfs.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>

namespace voltree::daemon {
namespace {

constexpr uint64_t kFp = 0x1234abcdull;
constexpr uint32_t kPayload = 10000;

struct TempDir {
  std::string path;
  TempDir() {
    char t[] = "/tmp/voltree-disk-XXXXXX";
    path = ::mkdtemp(t);
  }
  ~TempDir() { std::filesystem::remove_all(path); }
};

std::vector<uint8_t> block(uint64_t seed) {
  std::vector<uint8_t> b(kPayload);
  std::mt19937_64 r(seed);
  for (auto& x : b) x = static_cast<uint8_t>(r());
  return b;
}

DiskTier::Options opts(const std::string& dir, uint32_t slots) {
  DiskTier::Options o;
  o.dir = dir;
  o.payload_capacity = kPayload;
  o.capacity_bytes = kDiskHeaderBytes + uint64_t{slots} * 12288;  // stride for 10000 B
  return o;
}

std::unique_ptr<DiskTier> open_tier(const DiskTier::Options& o,
                                    std::unique_ptr<BlockFile> f = nullptr) {
  auto t = DiskTier::Open(o, std::move(f));
  EXPECT_TRUE(t.ok()) << t.status().ToString();
  return t.ok() ? std::move(t).value() : nullptr;
}

// Writes block n (its bytes from seed n) through the tier's index and I/O.
uint32_t spill(DiskTier& t, uint64_t n, uint64_t lfu = lfu_new(0), uint32_t now = 0) {
  auto d = t.reserve(kFp, NodeId(n), lfu, kPayload, now);
  EXPECT_TRUE(d.has_value());
  if (!d) return kNoSlot;
  auto b = block(n);
  Status s = t.write_block(*d, kFp, NodeId(n), lfu, b.data(), kPayload);
  t.commit(*d, s);
  EXPECT_TRUE(s.ok()) << s.ToString();
  return *d;
}

Status read_back(DiskTier& t, uint64_t n, std::vector<uint8_t>* out) {
  uint32_t d = t.find(kFp, NodeId(n));
  if (d == kNoSlot) return Status::NotFound("not on disk");
  out->assign(kPayload, 0);
  t.begin_read(d);
  Status s = t.read_block(d, kFp, NodeId(n), out->data(), kPayload);
  t.end_read(d, s);
  return s;
}

void flip_bit(const std::string& file, uint64_t offset, int bit) {
  int fd = ::open(file.c_str(), O_RDWR);
  ASSERT_GE(fd, 0);
  uint8_t b;
  ASSERT_EQ(::pread(fd, &b, 1, static_cast<off_t>(offset)), 1);
  b ^= static_cast<uint8_t>(1u << bit);
  ASSERT_EQ(::pwrite(fd, &b, 1, static_cast<off_t>(offset)), 1);
  ::close(fd);
}

TEST(DiskTier, RoundTripSurvivesRestartWithLfuWords) {
  TempDir dir;
  {
    auto t = open_tier(opts(dir.path, 16));
    ASSERT_TRUE(t);
    EXPECT_TRUE(t->scan_report().reformatted);
    EXPECT_EQ(t->slot_count(), 16u);
    for (uint64_t n = 1; n <= 10; ++n) spill(*t, n);
    EXPECT_EQ(t->valid_count(), 10u);
    t->update_lfu(t->find(kFp, NodeId(3)), lfu_pack(0, 77, 0));
    ASSERT_TRUE(t->flush().ok());
  }
  auto t = open_tier(opts(dir.path, 16));
  ASSERT_TRUE(t);
  EXPECT_FALSE(t->scan_report().reformatted);
  EXPECT_EQ(t->valid_count(), 10u);
  for (uint64_t n = 1; n <= 10; ++n) {
    std::vector<uint8_t> got;
    ASSERT_TRUE(read_back(*t, n, &got).ok()) << n;
    EXPECT_EQ(got, block(n));
  }
  EXPECT_EQ(lfu_counter(t->lfu(t->find(kFp, NodeId(3)))), 77);
  EXPECT_EQ(t->find(kFp + 1, NodeId(3)), kNoSlot) << "another store's fingerprint";
}

TEST(DiskTier, FlippedPayloadBitIsCorruptionAndTheCopyIsDropped) {
  TempDir dir;
  const std::string file = dir.path + "/blocks.dat";
  {
    auto t = open_tier(opts(dir.path, 8));
    uint32_t d = spill(*t, 5);
    ASSERT_TRUE(t->flush().ok());
    flip_bit(file, t->slot_offset(d) + sizeof(DiskSlotHeader) + 1234, 3);
    std::vector<uint8_t> got;
    Status s = read_back(*t, 5, &got);
    EXPECT_TRUE(s.IsCorruption()) << s.ToString();
    EXPECT_EQ(t->corrupt_reads(), 1u);
    EXPECT_EQ(t->find(kFp, NodeId(5)), kNoSlot) << "dropped, to be rebuilt";
    EXPECT_EQ(t->valid_count(), 0u);
  }
  auto t = open_tier(opts(dir.path, 8));
  EXPECT_EQ(t->valid_count(), 0u) << "the bad copy's header was cleared";
}

TEST(DiskTier, CorruptHeaderIsDroppedAtStartup) {
  TempDir dir;
  const std::string file = dir.path + "/blocks.dat";
  uint64_t off;
  {
    auto t = open_tier(opts(dir.path, 8));
    spill(*t, 1);
    uint32_t d = spill(*t, 2);
    off = t->slot_offset(d) + 17;  // inside the node id
  }
  flip_bit(file, off, 0);
  auto t = open_tier(opts(dir.path, 8));
  EXPECT_EQ(t->scan_report().bad_headers, 1u);
  EXPECT_EQ(t->valid_count(), 1u);
  EXPECT_NE(t->find(kFp, NodeId(1)), kNoSlot);
  EXPECT_EQ(t->find(kFp, NodeId(2)), kNoSlot);
}

TEST(DiskTier, EvictsTheLeastVisitedButNotWhatIsBeingRead) {
  TempDir dir;
  auto t = open_tier(opts(dir.path, 3));
  spill(*t, 1, lfu_pack(0, 9, 0));
  spill(*t, 2, lfu_pack(0, 3, 0));
  spill(*t, 3, lfu_pack(0, 6, 0));
  const uint32_t busy = t->find(kFp, NodeId(2));
  t->begin_read(busy);
  spill(*t, 4, lfu_pack(0, 7, 0));  // full: evicts 3 (rank 6), since 2 is being read
  t->end_read(busy, Status::Ok());
  EXPECT_NE(t->find(kFp, NodeId(2)), kNoSlot);
  EXPECT_EQ(t->find(kFp, NodeId(3)), kNoSlot);
  spill(*t, 5, lfu_pack(0, 7, 0));  // now 2 (rank 3) goes
  EXPECT_EQ(t->find(kFp, NodeId(2)), kNoSlot);
  EXPECT_EQ(t->evictions(), 2u);
  std::vector<uint8_t> got;
  ASSERT_TRUE(read_back(*t, 4, &got).ok());
  EXPECT_EQ(got, block(4));
  EXPECT_FALSE(t->reserve(kFp, NodeId(4), 0, kPayload, 0)) << "already on disk";
  EXPECT_FALSE(t->reserve(kFp, NodeId(9), 0, kPayload + 1, 0)) << "larger than a slot";
}

// The real file, failing every write after the first `ok_writes` (a disk that fills up).
class FailingFile final : public BlockFile {
 public:
  FailingFile(std::unique_ptr<BlockFile> real, int ok_writes)
      : real_(std::move(real)), left_(ok_writes) {}
  Status read_at(void* b, size_t n, uint64_t o) override { return real_->read_at(b, n, o); }
  Status write_at(const void* a, size_t an, const void* b, size_t bn, uint64_t o) override {
    if (left_-- <= 0) return Status::IoError("blocks.dat: write: No space left on device");
    return real_->write_at(a, an, b, bn, o);
  }
  Status resize(uint64_t n) override { return real_->resize(n); }
  Result<uint64_t> size() override { return real_->size(); }
  Status sync() override { return real_->sync(); }

 private:
  std::unique_ptr<BlockFile> real_;
  std::atomic<int> left_;
};

TEST(DiskTier, AWriteErrorStopsSpillingAndReadsGoOn) {
  TempDir dir;
  auto real = open_posix_block_file(dir.path + "/blocks.dat");
  ASSERT_TRUE(real.ok());
  // Writes: the file header, then two blocks; the third block fails.
  auto t = open_tier(opts(dir.path, 8), std::make_unique<FailingFile>(std::move(real).value(), 3));
  ASSERT_TRUE(t);
  spill(*t, 1);
  spill(*t, 2);
  auto d = t->reserve(kFp, NodeId(3), 0, kPayload, 0);
  ASSERT_TRUE(d);
  auto b = block(3);
  Status s = t->write_block(*d, kFp, NodeId(3), 0, b.data(), kPayload);
  EXPECT_FALSE(s.ok());
  t->commit(*d, s);
  EXPECT_FALSE(t->writable());
  EXPECT_EQ(t->write_errors(), 1u);
  EXPECT_EQ(t->find(kFp, NodeId(3)), kNoSlot);
  EXPECT_FALSE(t->reserve(kFp, NodeId(4), 0, kPayload, 0)) << "spilling is off";
  std::vector<uint8_t> got;
  ASSERT_TRUE(read_back(*t, 2, &got).ok()) << "serving from the tier goes on";
  EXPECT_EQ(got, block(2));
}

TEST(DiskTier, IncompatibleFileIsReformattedAndSizeChangesKeepWhatFits) {
  TempDir dir;
  {
    auto t = open_tier(opts(dir.path, 8));
    for (uint64_t n = 1; n <= 8; ++n) spill(*t, n);
  }
  {
    auto t = open_tier(opts(dir.path, 4));  // smaller: slots 4..7 are gone
    EXPECT_FALSE(t->scan_report().reformatted);
    EXPECT_EQ(t->valid_count(), 4u);
    EXPECT_EQ(t->slot_count(), 4u);
  }
  auto o = opts(dir.path, 8);
  o.payload_capacity = kPayload * 2;  // the daemon now serves a store with bigger blocks
  auto t = open_tier(o);
  EXPECT_TRUE(t->scan_report().reformatted);
  EXPECT_EQ(t->valid_count(), 0u);
}

TEST(DiskTier, OneDaemonPerSpillDir) {
  TempDir dir;
  auto a = open_tier(opts(dir.path, 4));
  ASSERT_TRUE(a);
  auto b = DiskTier::Open(opts(dir.path, 4));
  ASSERT_FALSE(b.ok());
  EXPECT_EQ(b.status().code(), Status::Code::kUnavailable) << b.status().ToString();
}

// The file is sparse: a tier larger than the free space opened (a --disk of 1T with 50 GB
// free) and would have filled the disk as it spilled. It is refused with the numbers, and
// the daemon runs without one (daemon.cc).
TEST(DiskTier, ATierLargerThanTheFreeSpaceIsRefused) {
  TempDir dir;
  struct statvfs vfs;
  ASSERT_EQ(::statvfs(dir.path.c_str(), &vfs), 0);
  DiskTier::Options o = opts(dir.path, 4);
  o.capacity_bytes = uint64_t{vfs.f_bavail} * vfs.f_frsize + (uint64_t{64} << 30);
  auto t = DiskTier::Open(o);
  ASSERT_FALSE(t.ok());
  EXPECT_EQ(t.status().code(), Status::Code::kResourceExhausted) << t.status().ToString();
  EXPECT_NE(t.status().message().find("lower --disk"), std::string::npos) << t.status().ToString();
  EXPECT_FALSE(std::filesystem::exists(dir.path + "/blocks.dat"));
  EXPECT_TRUE(open_tier(opts(dir.path, 4)));  // one that fits still opens
}

// ---- issue 17 item 7: the spill directory and blocks.dat are never someone else's ----

std::string slurp(const std::string& path) {
  std::ifstream f(path);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

mode_t mode_of(const std::string& path) {
  struct stat st;
  return ::lstat(path.c_str(), &st) == 0 ? st.st_mode & 07777 : 0;
}

// A blocks.dat symlink planted in the spill dir pointed the daemon at its target, which
// it then truncated and formatted (as root: any file on the machine).
TEST(DiskTierPaths, APlantedSymlinkIsRefusedAndItsTargetIsUntouched) {
  TempDir dir;
  const std::string target = dir.path + "/precious";
  { std::ofstream(target) << "do not overwrite"; }
  ASSERT_EQ(::symlink(target.c_str(), (dir.path + "/blocks.dat").c_str()), 0);
  auto t = DiskTier::Open(opts(dir.path, 4));
  ASSERT_FALSE(t.ok());
  EXPECT_NE(t.status().message().find("symbolic link"), std::string::npos) << t.status().ToString();
  EXPECT_NE(t.status().message().find(dir.path + "/blocks.dat"), std::string::npos);
  EXPECT_EQ(slurp(target), "do not overwrite");
}

// O_NOFOLLOW does not see a hard link: the second link gives it away.
TEST(DiskTierPaths, AHardLinkedBlocksFileIsRefused) {
  TempDir dir;
  const std::string other = dir.path + "/other";
  { std::ofstream(other) << "someone's data"; }
  ASSERT_EQ(::link(other.c_str(), (dir.path + "/blocks.dat").c_str()), 0);
  auto t = DiskTier::Open(opts(dir.path, 4));
  ASSERT_FALSE(t.ok());
  EXPECT_NE(t.status().message().find("2 links"), std::string::npos) << t.status().ToString();
  EXPECT_EQ(slurp(other), "someone's data");
}

TEST(DiskTierPaths, ASymlinkedSpillDirIsRefused) {
  TempDir dir;
  ASSERT_EQ(::mkdir((dir.path + "/real").c_str(), 0700), 0);
  ASSERT_EQ(::symlink((dir.path + "/real").c_str(), (dir.path + "/spill").c_str()), 0);
  auto t = DiskTier::Open(opts(dir.path + "/spill", 4));
  ASSERT_FALSE(t.ok());
  EXPECT_NE(t.status().message().find("symbolic link"), std::string::npos) << t.status().ToString();
  EXPECT_FALSE(std::filesystem::exists(dir.path + "/real/blocks.dat"));
}

TEST(DiskTierPaths, AWorldWritableSpillDirIsRefused) {
  TempDir dir;
  const std::string spill = dir.path + "/spill";
  ASSERT_EQ(::mkdir(spill.c_str(), 0700), 0);
  ASSERT_EQ(::chmod(spill.c_str(), 0777), 0);
  auto t = DiskTier::Open(opts(spill, 4));
  ASSERT_FALSE(t.ok());
  EXPECT_NE(t.status().message().find("writable by every user"), std::string::npos)
      << t.status().ToString();
  EXPECT_FALSE(std::filesystem::exists(spill + "/blocks.dat"));
}

// Needs root to give a directory to another uid (CI runs as root).
TEST(DiskTierPaths, AnotherUsersSpillDirIsRefused) {
  if (::geteuid() != 0) GTEST_SKIP() << "needs root to chown a directory to another uid";
  TempDir dir;
  const std::string spill = dir.path + "/spill";
  ASSERT_EQ(::mkdir(spill.c_str(), 0755), 0);
  ASSERT_EQ(::chown(spill.c_str(), 54321, 54321), 0);
  auto t = DiskTier::Open(opts(spill, 4));
  ASSERT_FALSE(t.ok());
  EXPECT_NE(t.status().message().find("belongs to uid 54321"), std::string::npos)
      << t.status().ToString();
  EXPECT_FALSE(std::filesystem::exists(spill + "/blocks.dat"));
}

TEST(DiskTierPaths, AnotherUsersBlocksFileIsRefused) {
  if (::geteuid() != 0) GTEST_SKIP() << "needs root to chown a file to another uid";
  TempDir dir;
  const std::string file = dir.path + "/blocks.dat";
  { std::ofstream(file) << "theirs"; }
  ASSERT_EQ(::chown(file.c_str(), 54321, 54321), 0);
  auto t = DiskTier::Open(opts(dir.path, 4));
  ASSERT_FALSE(t.ok());
  EXPECT_NE(t.status().message().find("owner uid 54321"), std::string::npos) << t.status().ToString();
  EXPECT_EQ(slurp(file), "theirs");
}

// What the tier makes, and what it tightens: spilled blocks are the volume's voxels.
TEST(DiskTierPaths, TheSpillDirIsMade0700AndTheFile0600) {
  TempDir dir;
  const std::string spill = dir.path + "/a/spill";
  ASSERT_EQ(::mkdir((dir.path + "/a").c_str(), 0755), 0);
  ASSERT_EQ(::mkdir(spill.c_str(), 0755), 0);
  {
    auto t = open_tier(opts(spill, 4));
    ASSERT_TRUE(t);
  }
  EXPECT_EQ(mode_of(spill), 0700u);
  EXPECT_EQ(mode_of(spill + "/blocks.dat"), 0600u);
  ASSERT_EQ(::chmod((spill + "/blocks.dat").c_str(), 0644), 0);
  auto t = open_tier(opts(spill, 4));
  ASSERT_TRUE(t);
  EXPECT_EQ(mode_of(spill + "/blocks.dat"), 0600u);
}

}  // namespace
}  // namespace voltree::daemon
