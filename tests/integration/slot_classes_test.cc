// Slot size classes (issue 16 item 3) through a real voltreed serving two stores of
// different block sizes: the CT as i16 (78,608-byte blocks) and the same bytes read as u8
// (39,304-byte blocks). One segment, one arena of chunks shared by both classes on demand:
// the u8 store holds as many blocks as the bytes allow whatever it is served beside; the
// LFU victim is taken whatever its class; blocks read back bit-identical from both classes;
// a client whose slot was reused for the other class sees the generation change; the
// capacity contract counts bytes.
#include <gtest/gtest.h>

#include <algorithm>
#include <functional>

#include "client/daemon_block_source.h"
#include "integration/daemon_harness.h"
#include "storage/reconstruct.h"
#include "storage/store.h"

namespace voltree {
namespace {

using namespace testing_daemon;

constexpr uint64_t kI16BlockBytes = 34 * 34 * 34 * 2;  // 78,608
constexpr uint64_t kU8BlockBytes = 34 * 34 * 34;       // 39,304

// The CT's bytes as a u8 volume of 512x256x108 (32^3 blocks: 16x8x4 leaves).
std::string u8_store() {
  static TempDir* dir = new TempDir();
  static std::string made;
  if (!made.empty()) return made;
  const std::string raw = samples_dir() + "/cranium.raw";
  const std::string out = (*dir) / "ct-u8.voltree";
  const std::string cmd = voltree_bin() + " import " + raw +
                          " --dims 512x256x108 --type u8 --block 32 -q -o " + out + " > " + out +
                          ".log 2>&1";
  if (run(cmd) != 0) {
    ADD_FAILURE() << "import failed: " << cmd;
    return "";
  }
  made = out;
  return out;
}

class SlotClasses : public ::testing::Test {
 protected:
  void SetUp() override {
    i16_ = ct_store(32);
    u8_ = u8_store();
    ASSERT_FALSE(i16_.empty());
    ASSERT_FALSE(u8_.empty());
  }
  // A daemon serving `stores` in a --mem of about `i16_slots` i16 blocks.
  void start(std::vector<std::string> stores, uint32_t i16_slots, uint32_t workers = 1,
             bool disk = false) {
    std::vector<std::string> args = {"--mem", mem_for_slots(i16_slots, kI16BlockBytes),
                                     "--disk", disk ? "128M" : "0", "--workers", std::to_string(workers),
                                     "--no-prefetch", "--decay-seconds", "31536000"};
    if (disk) args.insert(args.end(), {"--spill-dir", dir_ / "spill"});
    args.insert(args.end(), stores.begin(), stores.end());
    d_ = std::make_unique<DaemonProcess>(dir_, args);
    ASSERT_TRUE(d_->wait_ready());
    auto c = client::Client::Connect(d_->socket());
    ASSERT_TRUE(c.ok());
    admin_ = *c;
  }
  std::unique_ptr<client::DaemonBlockSource> open(const std::string& store) {
    auto c = client::Client::Connect(d_->socket());
    EXPECT_TRUE(c.ok());
    if (!c.ok()) return nullptr;
    auto src = client::DaemonBlockSource::Open(*c, store);
    EXPECT_TRUE(src.ok()) << src.status().ToString();
    return src.ok() ? std::move(src).value() : nullptr;
  }
  static std::vector<NodeId> nodes_of(client::DaemonBlockSource& src) {
    Layout L(src.dataset().dims, src.dataset().block);
    std::vector<NodeId> all;
    for (int l = 0; l < L.levels(); ++l) {
      auto v = L.level_nodes(l);
      all.insert(all.end(), v.begin(), v.end());
    }
    return all;
  }
  // Acquires `cut` in batches of the connection's size, each visited once and released;
  // `each` sees every batch's views once they are all ready.
  // A batch that is not ready in time prints the daemon's counters and its log.
  void visit(client::DaemonBlockSource& src, const std::vector<NodeId>& cut,
             const std::function<void(const std::vector<BlockView>&)>& each = nullptr) {
    const size_t batch = std::max<size_t>(src.max_batch_blocks(), 1);
    for (size_t at = 0; at < cut.size(); at += batch) {
      std::vector<NodeId> part(cut.begin() + at, cut.begin() + std::min(cut.size(), at + batch));
      auto l = src.acquire(part);
      ASSERT_TRUE(l.ok()) << l.status().ToString();
      const Status st = (*l)->wait_all(std::chrono::seconds(60));
      ASSERT_TRUE(st.ok()) << "batch at " << at << " of " << cut.size() << " (" << part.size()
                           << " blocks): " << st.ToString() << "\n" << counters() << d_->log();
      if (each) each((*l)->ready());
    }
  }
  std::string counters() {
    std::string out;
    auto s = admin_->stats();
    if (!s.ok()) return "stats: " + s.status().ToString() + "\n";
    for (const auto& [k, v] : *s) out += k + "=" + std::to_string(v) + " ";
    return out + "\n";
  }
  // How many of `cut` are resident (acquire answers them at once), in batches.
  static size_t resident(client::DaemonBlockSource& src, const std::vector<NodeId>& cut) {
    size_t n = 0;
    for (NodeId id : cut) {
      auto l = src.acquire({id});
      EXPECT_TRUE(l.ok());
      if (l.ok()) n += (*l)->ready().size();
    }
    return n;
  }
  // Acquires `cut` in batches and compares every block with an in-process rebuild.
  void expect_identical_in_batches(client::DaemonBlockSource& src, const std::string& store,
                                   const std::vector<NodeId>& cut) {
    visit(src, cut, [&store](const std::vector<BlockView>& views) { expect_identical(store, views); });
  }
  // Reads every view and compares it with an in-process rebuild of the same node.
  static void expect_identical(const std::string& store, const std::vector<BlockView>& views) {
    auto st = Store::Open(store);
    ASSERT_TRUE(st.ok());
    Reconstructor rec(**st);
    std::vector<uint8_t> want(rec.block_bytes()), got(rec.block_bytes());
    for (const BlockView& v : views) {
      ASSERT_TRUE(copy_block(v, got.data(), got.size()).ok()) << v.id.ToString();
      ASSERT_TRUE(rec.reconstruct(v.id, want.data()).ok());
      ASSERT_EQ(got, want) << store << " " << v.id.ToString();
    }
  }

  TempDir dir_;
  std::string i16_, u8_;
  std::unique_ptr<DaemonProcess> d_;
  std::shared_ptr<client::Client> admin_;
};

TEST_F(SlotClasses, TheStatShowsOneClassPerBlockSizeInChunksOfOneSize) {
  start({i16_, u8_}, 64);
  EXPECT_EQ(stat(*admin_, "slot_classes"), 2u);
  EXPECT_EQ(stat(*admin_, "class0_block_bytes"), (kU8BlockBytes + 63) / 64 * 64);
  EXPECT_EQ(stat(*admin_, "class1_block_bytes"), (kI16BlockBytes + 63) / 64 * 64);
  EXPECT_EQ(stat(*admin_, "class2_block_bytes"), 0u);
  EXPECT_EQ(stat(*admin_, "class0_slots") + stat(*admin_, "class1_slots"), 0u)
      << "no chunk is given to a class before it needs one";
  const uint64_t slots = stat(*admin_, "slots");
  EXPECT_GE(slots, 62u);  // a u8 chunk holds two u8 slots: a few bytes more than an i16 slot
  EXPECT_LE(slots, 64u);
  auto u8 = open(u8_);
  ASSERT_TRUE(u8);
  const auto all = nodes_of(*u8);
  visit(*u8, {all.begin(), all.begin() + 9});
  EXPECT_EQ(stat(*admin_, "class0_used"), 9u);
  EXPECT_EQ(stat(*admin_, "class0_slots"), 10u) << "five chunks of two";
  int rc = -1;
  auto out = capture(voltree_bin() + " stat --socket " + d_->socket(), &rc);
  EXPECT_EQ(rc, 0);
  EXPECT_NE(out.find("class1_block_bytes"), std::string::npos) << out;
  EXPECT_EQ(out.find("class2_block_bytes"), std::string::npos) << "only the classes it has: " << out;
}

// Issue 16: "a u8 store next to a f32 one gets 4x fewer blocks" (here i16: 2x). With
// classes, the u8 store beside the i16 one holds as many blocks as it does alone.
TEST_F(SlotClasses, AU8StoreBesideALargerOneHoldsAsManyBlocksAsTheBytesAllow) {
  size_t alone = 0, beside = 0;
  {
    start({u8_}, 48);
    auto u8 = open(u8_);
    ASSERT_TRUE(u8);
    const auto all = nodes_of(*u8);
    ASSERT_GT(all.size(), 200u) << "more than the cache holds";
    visit(*u8, all);
    alone = stat(*admin_, "resident_blocks");
    d_.reset();
  }
  {
    start({i16_, u8_}, 48);
    auto u8 = open(u8_);
    ASSERT_TRUE(u8);
    visit(*u8, nodes_of(*u8));
    beside = stat(*admin_, "resident_blocks");
    EXPECT_EQ(stat(*admin_, "class0_used"), beside) << "all of them u8 blocks";
  }
  // --mem of 48 i16 slots: about 96 u8 blocks (each a half chunk).
  EXPECT_GE(alone, 90u);
  EXPECT_GE(beside, 90u) << "one slot size for both stores held " << 48 << " at most";
  EXPECT_GE(static_cast<double>(beside), 0.95 * static_cast<double>(alone))
      << "beside " << beside << ", alone " << alone;
}

// The victim is the least visited block whatever its class: i16 blocks visited often stay
// while u8 blocks stream through; i16 blocks visited once make room for the u8 ones; then
// the i16 store takes its chunks back from u8 blocks visited once. Every block read back
// is the store's, from either class.
TEST_F(SlotClasses, EvictionIsLfuAcrossClassesAndBlocksReadBackBitIdentical) {
  start({i16_, u8_}, 48, 2);
  auto i16 = open(i16_);
  auto u8 = open(u8_);
  ASSERT_TRUE(i16 && u8);
  const auto inodes = nodes_of(*i16), unodes = nodes_of(*u8);
  const std::vector<NodeId> hot(inodes.begin(), inodes.begin() + 9);       // levels 0-1
  const std::vector<NodeId> cold(inodes.begin() + 9, inodes.begin() + 29);  // level 2
  for (int i = 0; i < 10; ++i) visit(*i16, hot);
  visit(*i16, cold);
  visit(*u8, unodes);  // ~600 blocks through ~96 slots' bytes
  EXPECT_GT(stat(*admin_, "evictions"), 400u);
  EXPECT_GT(stat(*admin_, "class0_used"), 60u) << "u8 blocks in the i16 blocks' chunks";
  // (resident() acquires: what is not resident is rebuilt, so the u8 count comes first.)
  EXPECT_EQ(resident(*i16, hot), hot.size()) << "visited ten times: kept against u8 blocks";
  EXPECT_LE(resident(*i16, cold), 2u) << "visited once, before the u8 blocks: evicted for them";

  // Back to the i16 store: it takes chunks from u8 blocks visited once.
  const std::vector<NodeId> more(inodes.begin() + 29, inodes.begin() + 59);
  visit(*i16, more);
  EXPECT_EQ(resident(*i16, more), more.size());
  EXPECT_EQ(resident(*i16, hot), hot.size());
  EXPECT_GE(stat(*admin_, "class1_slots"), hot.size() + more.size());

  // Bit-identical from both classes, after chunks changed class both ways.
  for (auto* src : {i16.get(), u8.get()}) {
    const auto& all = src == i16.get() ? inodes : unodes;
    std::vector<NodeId> cut = src == i16.get() ? more : std::vector<NodeId>(all.end() - 30, all.end());
    auto l = src->acquire(cut);
    ASSERT_TRUE(l.ok());
    ASSERT_TRUE((*l)->wait_all(std::chrono::seconds(60)).ok());
    expect_identical(src == i16.get() ? i16_ : u8_, (*l)->ready());
  }
}

// With a disk tier: the blocks a chunk gives up when it changes class are spilled from
// where they lay (before the new class's blocks are written over them) and come back
// bit-identical from disk, for both classes.
TEST_F(SlotClasses, BlocksSpilledWhenTheirChunkChangesClassComeBackBitIdentical) {
  start({i16_, u8_}, 40, 2, /*disk=*/true);
  auto i16 = open(i16_);
  auto u8 = open(u8_);
  ASSERT_TRUE(i16 && u8);
  const auto inodes = nodes_of(*i16), unodes = nodes_of(*u8);
  visit(*i16, inodes);
  visit(*u8, unodes);  // takes the i16 blocks' chunks (spilled)
  visit(*i16, inodes);  // takes them back from u8 blocks (two a chunk, spilled)
  EXPECT_GT(stat(*admin_, "spilled_blocks"), 500u);
  const uint64_t disk_hits = stat(*admin_, "disk_hits");
  EXPECT_GT(disk_hits, 200u) << "the i16 blocks came back from disk";
  expect_identical_in_batches(*u8, u8_, unodes);
  expect_identical_in_batches(*i16, i16_, inodes);
  EXPECT_GT(stat(*admin_, "disk_hits"), disk_hits + 200) << "and the u8 ones";
  EXPECT_EQ(stat(*admin_, "disk_corrupt"), 0u);
  EXPECT_EQ(stat(*admin_, "failed_blocks"), 0u);
}

// A lease lost with its connection: its u8 slots are reused, here for i16 blocks (their
// chunks change class), and the client sees the generation change, never the new bytes.
TEST_F(SlotClasses, ASlotReusedForAnotherClassIsDetectedByTheClient) {
  start({i16_, u8_}, 40);
  auto c = client::Client::Connect(d_->socket());
  ASSERT_TRUE(c.ok());
  auto u8 = client::DaemonBlockSource::Open(*c, u8_);
  ASSERT_TRUE(u8.ok());
  Layout L((*u8)->dataset().dims, (*u8)->dataset().block);
  const auto leaves = L.level_nodes(L.levels() - 1);
  auto lease = (*u8)->acquire({leaves.begin(), leaves.begin() + 24});
  ASSERT_TRUE(lease.ok());
  ASSERT_TRUE((*lease)->wait_all(std::chrono::seconds(60)).ok());
  const std::vector<BlockView> views = (*lease)->ready();
  for (const BlockView& v : views) ASSERT_TRUE(v.intact());
  std::vector<uint8_t> bad(client::wire::kFrameHeaderBytes, 0);
  bad[4] = 200;  // a bad type: the daemon closes the connection and drops the pins
  ASSERT_TRUE((*c)->send_raw_for_test(bad).ok());
  EXPECT_EQ(wait_stat(*admin_, "leases", [](uint64_t v) { return v == 0; }), 0u);

  // The i16 store fills the cache: every chunk goes to i16 blocks.
  auto i16 = open(i16_);
  ASSERT_TRUE(i16);
  visit(*i16, nodes_of(*i16));
  EXPECT_EQ(stat(*admin_, "class0_used"), 0u) << "every u8 block was evicted";
  int reused = 0;
  std::vector<uint8_t> got(kU8BlockBytes);
  for (const BlockView& v : views) {
    Status s = copy_block(v, got.data(), got.size());
    EXPECT_FALSE(s.ok()) << v.id.ToString() << " read after its slot was reused";
    if (!s.ok()) {
      EXPECT_EQ(s.code(), Status::Code::kUnavailable) << s.ToString();
      ++reused;
    }
  }
  EXPECT_EQ(reused, static_cast<int>(views.size()));
}

// The capacity contract in bytes: a u8 cut twice as many blocks as the i16 capacity is
// admitted whole (each u8 block costs half a chunk), one larger than the bytes is refused
// with the numbers in u8 blocks; lease_bytes counts each block's cost.
TEST_F(SlotClasses, TheCapacityContractCountsBytes) {
  start({i16_, u8_}, 64);
  const uint64_t cap = stat(*admin_, "lease_capacity");          // in i16 blocks (chunks)
  const uint64_t cap_bytes = stat(*admin_, "lease_capacity_bytes");
  const uint64_t chunk = cap_bytes / cap;
  EXPECT_GE(chunk, (kI16BlockBytes + 63) / 64 * 64);
  auto u8 = open(u8_);
  ASSERT_TRUE(u8);
  Layout L(u8->dataset().dims, u8->dataset().block);
  const auto leaves = L.level_nodes(L.levels() - 1);
  // Leaves with their ancestors (cold: all rebuilt) within the bytes, more than cap.
  const size_t n = static_cast<size_t>(cap) + 20;
  std::vector<NodeId> cut(leaves.begin(), leaves.begin() + n);
  auto l = u8->acquire(cut);
  ASSERT_TRUE(l.ok()) << l.status().ToString();
  ASSERT_TRUE((*l)->wait_all(std::chrono::seconds(60)).ok());
  EXPECT_EQ((*l)->ready().size(), n);
  const uint64_t held = stat(*admin_, "lease_blocks");
  EXPECT_GT(held, n);  // and the ancestors their rebuilds pinned
  EXPECT_EQ(stat(*admin_, "lease_bytes"), held * (chunk / 2));
  EXPECT_LE(stat(*admin_, "lease_bytes"), cap_bytes);
  l->reset();
  EXPECT_EQ(wait_stat(*admin_, "lease_bytes", [](uint64_t v) { return v == 0; }), 0u);

  std::vector<NodeId> big(leaves.begin(), leaves.begin() + std::min<size_t>(leaves.size(), 2 * cap + 40));
  auto refused = u8->acquire(big);
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.status().code(), Status::Code::kResourceExhausted);
  EXPECT_NE(refused.status().message().find("leases may hold " + std::to_string(cap_bytes / (chunk / 2))),
            std::string::npos) << refused.status().ToString();
}

}  // namespace
}  // namespace voltree
