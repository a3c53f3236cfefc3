// The shared segment: created 0600 (0640 for a group), pre-faulted, read-only to clients,
// unlinked on destruction; stale segments of dead daemons are removed.
#include "daemon/segment.h"

#include <gtest/gtest.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <boost/interprocess/shared_memory_object.hpp>
#include <cstring>

#include "client/segment_view.h"
#include "storage/block_source.h"

namespace voltree::daemon {
namespace {

namespace wire = client::wire;

std::string unique_name(const char* tag) {
  return "/voltreed-test-" + std::string(tag) + "-" + std::to_string(::getpid());
}

mode_t shm_mode(const std::string& name) {
  struct stat st;
  if (::stat(("/dev/shm" + name).c_str(), &st) != 0) return 0;
  return st.st_mode & 0777;
}

TEST(Segment, LayoutModeAndReadOnlyAttach) {
  const std::string name = unique_name("a");
  Segment::Options o;
  o.slot_count = 10;
  o.slot_bytes = 1000;
  auto seg = Segment::Create(name, o);
  ASSERT_TRUE(seg.ok()) << seg.status().ToString();
  Segment& s = **seg;
  EXPECT_EQ(shm_mode(name), 0600u);
  EXPECT_EQ(s.slot_count(), 10u);
  EXPECT_EQ(s.slot_stride(), 1024u) << "rounded up to 64";
  EXPECT_EQ(s.bytes(), Segment::bytes_for(o));
  EXPECT_EQ(s.bytes() % 4096, 0u);
  for (uint32_t i = 0; i < 10; ++i) {
    EXPECT_EQ(reinterpret_cast<uintptr_t>(s.slot(i)) % 64, 0u);
    EXPECT_EQ(s.slot_info(i)->dataset, wire::kNoDataset);
  }
  EXPECT_LE(s.slot(9) + 1024, reinterpret_cast<uint8_t*>(const_cast<wire::SegmentHeader*>(s.header())) + s.bytes());

  std::memset(s.slot(3), 0xab, 1000);
  *s.slot_info(3) = wire::SlotInfo{42, 1, 1000, 0, s.slot_info(3)->offset};
  auto view = client::SegmentView::Attach(name, s.bytes());
  ASSERT_TRUE(view.ok()) << view.status().ToString();
  EXPECT_EQ((*view)->slot_count(), 10u);
  EXPECT_EQ((*view)->slot(3)[999], 0xab);
  EXPECT_EQ((*view)->slot_info(3).node, 42u);
  // What the daemon writes later is seen through the same mapping.
  s.slot(4)[0] = 7;
  EXPECT_EQ((*view)->slot(4)[0], 7);

  auto wrong = client::SegmentView::Attach(name, s.bytes() + 4096);
  EXPECT_FALSE(wrong.ok()) << "size disagrees with the daemon's word";

  // The client names the daemon's uid (SO_PEERCRED): a segment of that name made by
  // anyone else is not read.
  EXPECT_TRUE(client::SegmentView::Attach(name, s.bytes(), ::geteuid()).ok());
  auto foreign = client::SegmentView::Attach(name, s.bytes(), ::geteuid() + 1);
  ASSERT_FALSE(foreign.ok());
  EXPECT_NE(foreign.status().message().find("does not belong to the daemon's uid"),
            std::string::npos) << foreign.status().ToString();
}

// The slot generation is a seqlock: odd while a slot is refilled, even once its SlotInfo
// names the new block, different after every reuse; a client sees each step through its
// read-only mapping, and the header's live capacity fields too.
TEST(Segment, GenerationsChangeOnEveryRefillAndTheSharesAreLive) {
  const std::string name = unique_name("g");
  Segment::Options o;
  o.slot_count = 4;
  o.slot_bytes = 256;
  auto seg = Segment::Create(name, o);
  ASSERT_TRUE(seg.ok()) << seg.status().ToString();
  Segment& s = **seg;
  auto view = client::SegmentView::Attach(name, s.bytes());
  ASSERT_TRUE(view.ok()) << view.status().ToString();
  const client::SegmentView& v = **view;
  EXPECT_EQ(v.generation(2), 0u);
  BlockView b;
  b.id = NodeId(0);
  b.voxels = v.slot(2);
  b.generation = v.generation_word(2);
  b.expected_generation = v.generation(2);
  EXPECT_TRUE(b.intact());
  uint64_t last = v.generation(2);
  for (int i = 0; i < 3; ++i) {
    s.begin_fill(2);
    EXPECT_EQ(v.generation(2) % 2, 1u) << "odd while refilled";
    EXPECT_FALSE(b.intact()) << "a reader of the old block sees the refill";
    s.end_fill(2);
    EXPECT_EQ(v.generation(2) % 2, 0u);
    EXPECT_GT(v.generation(2), last);
    last = v.generation(2);
  }
  EXPECT_FALSE(b.intact());
  std::vector<uint8_t> dst(256);
  Status st = copy_block(b, dst.data(), dst.size());
  EXPECT_EQ(st.code(), Status::Code::kUnavailable) << st.ToString();
  b.expected_generation = last;
  EXPECT_TRUE(copy_block(b, dst.data(), dst.size()).ok());
  EXPECT_EQ(v.generation(1), 0u) << "other slots untouched";

  EXPECT_EQ(v.lease_capacity(), 0u);
  s.set_capacity(3 * 256, 2 * 256);  // bytes; the u32 fields in slots of the largest class
  EXPECT_EQ(v.lease_capacity(), 3u);
  EXPECT_EQ(v.connection_share(), 2u);
  EXPECT_EQ(v.lease_capacity_bytes(), 3u * 256);
  EXPECT_EQ(v.connection_share_bytes(), 2u * 256);
}

// Classes: chunks of one size, each slot's bytes where its SlotInfo's offset says, the class
// table in the header for the clients (their batches are counted in a block's cost).
TEST(Segment, SlotClassesShareChunksOfOneSize) {
  const SlotPlan one = SlotPlan::For({1000});
  EXPECT_EQ(one.chunk_bytes, 1024u);
  EXPECT_EQ(one.per_chunk, std::vector<uint32_t>{1});
  // u8 and f32 32^3 blocks with apron: 39,304 and 157,216 bytes. The chunk is one f32
  // slot rounded up to four u8 ones (192 bytes lost to the f32 class).
  const SlotPlan p = SlotPlan::For({157216, 39304, 39304});
  ASSERT_EQ(p.classes(), 2u);
  EXPECT_EQ(p.strides, (std::vector<uint64_t>{39360, 157248}));
  EXPECT_EQ(p.chunk_bytes, 4u * 39360);
  EXPECT_EQ(p.per_chunk, (std::vector<uint32_t>{4, 1}));
  EXPECT_EQ(p.class_for(39304), 0u);
  EXPECT_EQ(p.class_for(40000), 1u);
  EXPECT_EQ(p.class_for(200000), 2u) << "none";
  EXPECT_EQ(p.cost(0), 39360u);
  EXPECT_EQ(p.cost(1), 4u * 39360);
  // 16^3 and 32^3 u8 blocks: 5,832 and 39,304 bytes; within 2 % waste takes 3 big slots.
  const SlotPlan q = SlotPlan::For({5832, 39304});
  for (uint32_t k = 0; k < q.classes(); ++k) {
    EXPECT_LE(q.chunk_bytes % q.strides[k], q.chunk_bytes / 50) << k;
  }
  // More sizes than classes: the closest merge upwards.
  std::vector<uint64_t> many;
  for (uint64_t b = 1; b <= 12; ++b) many.push_back(b * 4096);
  EXPECT_EQ(SlotPlan::For(many).classes(), wire::kMaxSlotClasses);
  EXPECT_EQ(SlotPlan::For(many).strides.back(), 12u * 4096);

  const std::string name = unique_name("c");
  Segment::Options o;
  o.plan = p;
  o.chunk_count = 5;
  auto seg = Segment::Create(name, o);
  ASSERT_TRUE(seg.ok()) << seg.status().ToString();
  Segment& s = **seg;
  EXPECT_EQ(s.slot_count(), 20u) << "four ids a chunk";
  EXPECT_EQ(s.slot_stride(), 157248u);
  auto view = client::SegmentView::Attach(name, s.bytes());
  ASSERT_TRUE(view.ok()) << view.status().ToString();
  const wire::SegmentHeader& h = (*view)->header();
  EXPECT_EQ(h.class_count, 2u);
  EXPECT_EQ(h.chunk_count, 5u);
  EXPECT_EQ(wire::slot_class_for(h, 39304), 0u);
  EXPECT_EQ(wire::slot_cost(h, 0), 39360u);
  // A u8 block in chunk 2, slot 3: its SlotInfo says where.
  const uint64_t off = s.offset_of(2, 3, 0);
  std::memset(s.at(off), 0x5a, 39304);
  *s.slot_info(2 * 4 + 3) = wire::SlotInfo{7, 0, 39304, 2, off};
  EXPECT_EQ((*view)->slot(11, 39304)[39303], 0x5a);
  EXPECT_EQ((*view)->slot(11, 39304), (*view)->at(off, 0));
  *s.slot_info(1) = wire::SlotInfo{7, 0, 39304, 2, s.bytes() - 100};
  EXPECT_EQ((*view)->slot(1, 39304), nullptr) << "an offset past the end is never followed";
  s.set_capacity(3 * p.chunk_bytes, p.chunk_bytes);
  EXPECT_EQ((*view)->batch_blocks(), 1u) << "a share of one f32 block: at least 1";
  EXPECT_EQ((*view)->batch_blocks(39304), 3u) << "four u8 blocks a chunk, three quarters";
}

TEST(SegmentDeathTest, ClientsCannotWrite) {
  // "fast": the child is forked at the statement and shares this mapping; the threadsafe
  // style would re-run the test in the child, creating (and leaking) a segment of its own.
  GTEST_FLAG_SET(death_test_style, "fast");
  const std::string name = unique_name("ro");
  Segment::Options o;
  o.slot_count = 2;
  o.slot_bytes = 64;
  auto seg = Segment::Create(name, o);
  ASSERT_TRUE(seg.ok());
  auto view = client::SegmentView::Attach(name, (*seg)->bytes());
  ASSERT_TRUE(view.ok());
  const uint8_t* p = (*view)->slot(0);
  EXPECT_DEATH({ *const_cast<volatile uint8_t*>(p) = 1; }, "");
}

TEST(Segment, GroupModeAndUnlinkOnDestroy) {
  const std::string name = unique_name("g");
  Segment::Options o;
  o.slot_count = 2;
  o.slot_bytes = 64;
  o.group_readable = true;
  o.group = ::getgid();
  {
    auto seg = Segment::Create(name, o);
    ASSERT_TRUE(seg.ok()) << seg.status().ToString();
    EXPECT_EQ(shm_mode(name), 0640u);
    auto again = Segment::Create(name, o);
    EXPECT_FALSE(again.ok()) << "created exclusively";
    EXPECT_EQ(shm_mode(name), 0640u) << "the failed create did not remove the first";
  }
  EXPECT_EQ(shm_mode(name), 0u) << "unlinked";
}

TEST(Segment, TooBigForDevShmIsAClearError) {
  Segment::Options o;
  o.slot_count = 1u << 30;
  o.slot_bytes = 1u << 20;  // a petabyte
  auto seg = Segment::Create(unique_name("big"), o);
  ASSERT_FALSE(seg.ok());
  EXPECT_EQ(seg.status().code(), Status::Code::kResourceExhausted) << seg.status().ToString();
}

TEST(Segment, StaleSegmentsOfDeadDaemonsAreRemoved) {
  pid_t child = ::fork();
  if (child == 0) ::_exit(0);
  ASSERT_GT(child, 0);
  ::waitpid(child, nullptr, 0);  // a pid that no longer runs
  const std::string dead = wire::segment_name(::geteuid(), child);
  const std::string alive = wire::segment_name(::geteuid(), ::getppid());
  namespace bip = boost::interprocess;
  {
    bip::shared_memory_object a(bip::create_only, dead.c_str(), bip::read_write);
    bip::shared_memory_object b(bip::open_or_create, alive.c_str(), bip::read_write);
  }
  EXPECT_GE(remove_stale_segments(::geteuid()), 1);
  EXPECT_EQ(shm_mode(dead), 0u);
  EXPECT_NE(shm_mode(alive), 0u) << "its daemon (our parent process) still runs";
  bip::shared_memory_object::remove(alive.c_str());
}

// A daemon killed and not yet reaped (a zombie: a shell's `kill -9` of a background job
// before it waits) has no use for its segment either.
TEST(Segment, TheSegmentOfAZombieIsRemoved) {
  pid_t child = ::fork();
  if (child == 0) ::_exit(0);
  ASSERT_GT(child, 0);
  // Not reaped: wait until it is a zombie (WNOWAIT leaves it one).
  siginfo_t info{};
  ASSERT_EQ(::waitid(P_PID, static_cast<id_t>(child), &info, WEXITED | WNOWAIT), 0);
  const std::string zombie = wire::segment_name(::geteuid(), child);
  namespace bip = boost::interprocess;
  { bip::shared_memory_object z(bip::create_only, zombie.c_str(), bip::read_write); }
  EXPECT_GE(remove_stale_segments(::geteuid()), 1);
  EXPECT_EQ(shm_mode(zombie), 0u);
  ::waitpid(child, nullptr, 0);
}

}  // namespace
}  // namespace voltree::daemon
