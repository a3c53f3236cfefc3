// The capacity contract (daemon/README.md, "Capacity"): leases together hold at most the
// cache's lease capacity; a request that does not fit now waits in order and is admitted
// as pins are released; one that can never fit is refused with its numbers; viewers that
// keep their last cut while acquiring the next are not starved. And leases that cannot lie
// (protocol.h, SlotInfo generation): a slot reused under a lost lease is reported, never
// read as the block. Real voltreed processes and real client processes throughout.
#include <gtest/gtest.h>

#include <cstdlib>
#include <cstring>
#include <set>

#include "client/daemon_block_source.h"
#include "integration/daemon_harness.h"
#include "render/frame.h"
#include "render/gl_context.h"
#include "storage/reconstruct.h"
#include "storage/store.h"
#include "storage/transfer_function.h"

namespace voltree {
namespace {

using namespace testing_daemon;

constexpr uint64_t kCtBlockBytes = 34 * 34 * 34 * 2;

// Lease capacity for a cache of `slots` slots and `workers` workers (server.cc).
uint32_t capacity_of(uint32_t slots, uint32_t workers) {
  const uint32_t inflight = workers + 2 + std::min(6 * workers, slots / 128);  // daemon.cc
  return slots - std::min(slots / 2, slots / 16 + 2 * inflight);
}

// The ancestors of a cut's blocks: what the daemon counts beside a cold cut (server.cc,
// cut_ancestors).
size_t ancestors_of(const Layout& layout, const std::vector<NodeId>& cut) {
  std::set<uint64_t> in_cut, up;
  for (NodeId n : cut) in_cut.insert(n.raw());
  for (NodeId n : cut) {
    while (n.level() > 0) {
      n = layout.parent(n);
      if (!in_cut.count(n.raw())) up.insert(n.raw());
    }
  }
  return up.size();
}

// A client process: acquires `cut` (in batches of `batch` blocks, each released before the
// next; 0: one lease), waits for it, checks every block against its own reconstruction.
// Exit codes: 0 all good, 3 a wrong block, 10+ a failure on the way.
int whole_cut_client(const std::string& store_path, const std::string& socket,
                     const std::vector<NodeId>& cut, size_t batch) {
  auto c = client::Client::Connect(socket);
  if (!c.ok()) return 10;
  auto src = client::DaemonBlockSource::Open(*c, store_path);
  if (!src.ok()) return 11;
  auto store = Store::Open(store_path);
  if (!store.ok()) return 12;
  Reconstructor rec(**store);
  std::vector<uint8_t> want(rec.block_bytes()), got(rec.block_bytes());
  if (batch == 0) batch = cut.size();
  for (size_t at = 0; at < cut.size(); at += batch) {
    std::vector<NodeId> part(cut.begin() + at, cut.begin() + std::min(cut.size(), at + batch));
    auto lease = (*src)->acquire(part);
    if (!lease.ok()) return 13;
    if (!(*lease)->wait_all(std::chrono::seconds(120)).ok()) return 14;
    if ((*lease)->ready().size() != part.size()) return 15;
    for (const BlockView& v : (*lease)->ready()) {
      if (!copy_block(v, got.data(), got.size()).ok()) return 16;
      if (!rec.reconstruct(v.id, want.data()).ok()) return 17;
      if (got != want) return 3;
    }
  }
  return 0;
}

class Capacity : public ::testing::Test {
 protected:
  void SetUp() override {
    store_ = ct_store(32);
    ASSERT_FALSE(store_.empty());
    auto s = Store::Open(store_);
    ASSERT_TRUE(s.ok());
    layout_ = (*s)->layout();
    leaves_ = layout_.level_nodes(3);
    ASSERT_EQ(leaves_.size(), 256u);
  }
  void start(uint32_t slots, uint32_t workers, std::vector<std::string> extra = {},
             bool prefetch = false) {
    std::vector<std::string> args = {"--mem", mem_for_slots(slots, kCtBlockBytes), "--disk", "0",
                                     "--workers", std::to_string(workers)};
    if (!prefetch) args.push_back("--no-prefetch");
    args.insert(args.end(), extra.begin(), extra.end());
    args.push_back(store_);
    d_ = std::make_unique<DaemonProcess>(dir_, args);
    ASSERT_TRUE(d_->wait_ready());
    auto c = client::Client::Connect(d_->socket());
    ASSERT_TRUE(c.ok());
    admin_ = *c;
    ASSERT_EQ(stat(*admin_, "slots"), slots);
    ASSERT_EQ(stat(*admin_, "lease_capacity"), capacity_of(slots, workers));
  }
  std::vector<NodeId> leaves(size_t from, size_t n) const {
    return {leaves_.begin() + from, leaves_.begin() + from + n};
  }
  TempDir dir_;
  std::string store_;
  Layout layout_;
  std::vector<NodeId> leaves_;
  std::unique_ptr<DaemonProcess> d_;
  std::shared_ptr<client::Client> admin_;
};

// The pin stall of issue 16: clients whose cuts together exceed the cache each got part of
// their cut and waited for the rest forever. Now each cut waits whole until it fits.
TEST_F(Capacity, FourClientsWhoseCutsTogetherAreThreeTimesTheCacheAllFinish) {
  start(256, 2);  // capacity 232
  // A holder takes 56 leaves first (and their parents), so that all four requests must
  // wait: each needs its 192 leaves and their parents (up to 37 more).
  auto hc = client::Client::Connect(d_->socket());
  ASSERT_TRUE(hc.ok());
  auto holder_src = client::DaemonBlockSource::Open(*hc, store_);
  ASSERT_TRUE(holder_src.ok());
  auto held = (*holder_src)->acquire(leaves(200, 56));
  ASSERT_TRUE(held.ok());
  ASSERT_TRUE((*held)->wait_all(std::chrono::seconds(60)).ok());

  // Four cuts of 192 leaves (768 = 3x the 256 slots), overlapping each other but none of
  // the holder's leaves: each needs more than the holder leaves free whatever the order the
  // children arrive in. (With cuts 21 leaves apart, the last overlapped the holder by 55
  // leaves and fitted beside it: when it connected first it was admitted at once, and the
  // wait for four waiting requests timed out, 1 run in ~20 under ctest -j2.)
  std::vector<std::unique_ptr<ChildProcess>> kids;
  for (int k = 0; k < 4; ++k) {
    const std::vector<NodeId> cut = leaves(size_t(k) * 2, 192);
    kids.push_back(std::make_unique<ChildProcess>(
        [&, cut](int) { return whole_cut_client(store_, d_->socket(), cut, 0); }));
  }
  // Generous: the four forked children open the store and connect first, slowly on a loaded machine.
  EXPECT_EQ(wait_stat(*admin_, "waiting_requests", [](uint64_t v) { return v == 4; },
                      std::chrono::seconds(120)),
            4u);
  EXPECT_EQ(stat(*admin_, "waiting_blocks"), 768u);
  EXPECT_GE(stat(*admin_, "lease_blocks"), 56u);
  EXPECT_LE(stat(*admin_, "lease_blocks"), 232u);
  // `voltree stat` shows them.
  int rc = -1;
  const std::string out = capture(voltree_bin() + " stat --socket " + d_->socket(), &rc);
  EXPECT_EQ(rc, 0);
  const size_t at = out.find("waiting_requests");
  ASSERT_NE(at, std::string::npos) << out;
  EXPECT_EQ(std::strtoull(out.c_str() + at + std::strlen("waiting_requests"), nullptr, 10), 4u)
      << out;

  held.value().reset();  // room: the four are admitted one after another
  for (int k = 0; k < 4; ++k) {
    EXPECT_EQ(kids[size_t(k)]->wait(std::chrono::seconds(240)), 0) << "client " << k;
  }
  EXPECT_EQ(stat(*admin_, "waiting_requests"), 0u);
  EXPECT_GE(stat(*admin_, "waited_requests"), 4u);
  EXPECT_EQ(wait_stat(*admin_, "lease_blocks", [](uint64_t v) { return v == 0; }), 0u);
  EXPECT_EQ(wait_stat(*admin_, "pinned_blocks", [](uint64_t v) { return v == 0; }), 0u);
  EXPECT_EQ(stat(*admin_, "failed_blocks"), 0u);
  EXPECT_EQ(d_->stop(), 0);
}

// A waiting cut counts the parents its rebuilds would pin. When blocks become resident
// without anyone releasing a lease (here: the visibility board's prefetch), the cut may
// need fewer of them and fit: it is admitted then, not when the holder next moves (an idle
// viewer may never move).
TEST_F(Capacity, AWaitingCutIsAdmittedWhenTheBlocksItNeedsBecomeResident) {
  start(64, 1, {"--log-level", "debug"}, /*prefetch=*/true);
  const uint32_t cap = capacity_of(64, 1);
  ASSERT_EQ(cap, 54u);
  auto connect = [&]() {
    auto c = client::Client::Connect(d_->socket());
    EXPECT_TRUE(c.ok());
    auto s = client::DaemonBlockSource::Open(*c, store_);
    EXPECT_TRUE(s.ok());
    return std::move(*s);
  };
  // Y, a level-2 block, and the 8 leaves under it; the holder's leaves are under another
  // level-1 block.
  const std::vector<NodeId> l1 = layout_.level_nodes(1), l2 = layout_.level_nodes(2);
  const NodeId y = l2.front();
  NodeId kids[8];
  ASSERT_EQ(layout_.children(y, kids), 8);
  const std::vector<NodeId> under_y(kids, kids + 8);
  const NodeId other = l1.back();
  ASSERT_NE(layout_.parent(y), other);

  // Y becomes resident, held by nobody (acquired, then released).
  auto p = connect();
  {
    auto lease = p->acquire({y});
    ASSERT_TRUE(lease.ok());
    ASSERT_TRUE((*lease)->wait_all(std::chrono::seconds(60)).ok());
  }
  EXPECT_EQ(wait_stat(*admin_, "lease_blocks", [](uint64_t v) { return v == 0; }), 0u);

  // The holder takes leaves under `other` until it and its parents hold cap - 8 blocks: the
  // 8 leaves under Y fit beside it, not with Y, the parent their rebuilds pin.
  std::vector<NodeId> held_cut;
  for (NodeId leaf : leaves_) {
    NodeId up = leaf;
    while (up.level() > 1) up = layout_.parent(up);
    if (up != other) continue;
    held_cut.push_back(leaf);
    if (held_cut.size() + ancestors_of(layout_, held_cut) >= cap - 8) break;
  }
  ASSERT_EQ(held_cut.size() + ancestors_of(layout_, held_cut), cap - 8);
  auto h = connect();
  auto held = h->acquire(held_cut);
  ASSERT_TRUE(held.ok());
  ASSERT_TRUE((*held)->wait_all(std::chrono::seconds(60)).ok());
  ASSERT_EQ(stat(*admin_, "lease_blocks"), cap - 8);

  // The leaves under Y wait: 8 leaves and Y do not fit.
  auto w = connect();
  auto waiting = w->acquire(under_y);
  ASSERT_TRUE(waiting.ok());
  EXPECT_EQ(stat(*admin_, "waiting_requests"), 1u);

  // The viewer sees Y: the idle daemon prefetches its children. Once they are resident
  // their rebuilds need no parent, and the cut fits beside the holder, who holds on.
  ASSERT_TRUE(w->publish_visibility({{y, 0.9f}}).ok());
  EXPECT_GE(wait_stat(*admin_, "prefetched_blocks", [](uint64_t v) { return v >= 8; },
                      std::chrono::seconds(60)),
            8u);
  EXPECT_TRUE((*waiting)->wait_all(std::chrono::seconds(20)).ok())
      << "the cut still waits for a release (waiting_requests "
      << stat(*admin_, "waiting_requests") << ")";
  EXPECT_EQ((*waiting)->ready().size(), under_y.size());
  EXPECT_EQ(stat(*admin_, "waiting_requests"), 0u);
  EXPECT_LE(stat(*admin_, "lease_blocks"), cap);
  if (HasFailure()) {
    std::string log = d_->log();
    std::fprintf(stderr, "voltreed's log (the end):\n%s\n",
                 log.substr(log.size() > 20000 ? log.size() - 20000 : 0).c_str());
  }
}

// The same in batches of the connection's share, all four at once: no wait for the whole
// cache, and still every byte right.
TEST_F(Capacity, ClientsAcquiringInBatchesOfTheirShareAllFinish) {
  start(100, 2);
  auto c = client::Client::Connect(d_->socket());
  ASSERT_TRUE(c.ok());
  auto src = client::DaemonBlockSource::Open(*c, store_);
  ASSERT_TRUE(src.ok());
  const uint32_t cap = capacity_of(100, 2);
  EXPECT_EQ((*src)->lease_capacity(), cap);
  EXPECT_EQ((*c)->segment().batch_blocks(), cap / 4 * 3)
      << "one connection alone: the whole capacity, less room for the parents";
  EXPECT_EQ((*src)->max_batch_blocks(), cap / 4 * 3 / 2)
      << "a streaming frame's part: half of that (it holds two parts at once)";
  std::vector<std::unique_ptr<ChildProcess>> kids;
  for (int k = 0; k < 4; ++k) {
    const std::vector<NodeId> cut = leaves(size_t(k) * 60, 75);
    kids.push_back(std::make_unique<ChildProcess>(
        [&, cut](int) { return whole_cut_client(store_, d_->socket(), cut, cap / 4 * 3 / 4); }));
  }
  for (int k = 0; k < 4; ++k) {
    EXPECT_EQ(kids[size_t(k)]->wait(std::chrono::seconds(240)), 0) << "client " << k;
  }
  EXPECT_EQ(wait_stat(*admin_, "lease_blocks", [](uint64_t v) { return v == 0; }), 0u);
  EXPECT_EQ(d_->stop(), 0);
}

// A cut that can never fit is refused at once, with the numbers; the connection stays.
TEST_F(Capacity, ACutOverTheLeaseCapacityIsRefusedWithItsNumbers) {
  start(100, 2);
  auto src = client::DaemonBlockSource::Open(admin_, store_);
  ASSERT_TRUE(src.ok());
  const uint32_t cap = capacity_of(100, 2);
  ASSERT_EQ(cap, 86u);
  // The largest run of leaves that fits with its ancestors, and one more.
  size_t fit = 0;
  while (fit + 1 + ancestors_of(layout_, leaves(0, fit + 1)) <= cap) ++fit;
  const size_t over = fit + 1, with = over + ancestors_of(layout_, leaves(0, over));
  auto big = (*src)->acquire(leaves(0, over));
  ASSERT_FALSE(big.ok());
  EXPECT_EQ(big.status().code(), Status::Code::kResourceExhausted);
  const std::string want = "a cut of " + std::to_string(over) + " blocks (" +
                           std::to_string(with) + " with the parents";
  EXPECT_NE(big.status().message().find(want), std::string::npos) << big.status().ToString();
  EXPECT_NE(big.status().message().find("86 of its 100 slots"), std::string::npos)
      << big.status().ToString();
  // A cut naming one block twice holds one slot: the run that fits, and its first again.
  std::vector<NodeId> cut = leaves(0, fit);
  cut.push_back(cut.front());
  auto fits = (*src)->acquire(cut);
  ASSERT_TRUE(fits.ok()) << fits.status().ToString();
  EXPECT_TRUE((*fits)->wait_all(std::chrono::seconds(60)).ok());
  EXPECT_EQ(stat(*admin_, "lease_blocks"), fit + ancestors_of(layout_, leaves(0, fit)));
  EXPECT_EQ(stat(*admin_, "protocol_errors"), 0u);
}

// The viewer's pattern (render/frame.cc): it keeps its previous cuts while it acquires the
// next, which mostly overlaps them, and drops them once the new one is complete. Two
// renderers acquire large batches meanwhile. The viewer's overlap costs it nothing; its
// new cut, queued behind a renderer's batch that waits for the viewer's old cuts to go,
// is admitted when it fits (it holds leases: it may be what they wait for). Before that
// rule the renderers waited until they timed out.
TEST_F(Capacity, AViewerKeepingItsLastCutWhileAcquiringTheNextIsNotStarved) {
  start(120, 2, {"--log-level", "debug"});  // capacity 105
  const uint32_t cap = capacity_of(120, 2);
  ChildProcess viewer([&](int) {
    auto c = client::Client::Connect(d_->socket());
    if (!c.ok()) return 10;
    auto src = client::DaemonBlockSource::Open(*c, store_);
    if (!src.ok()) return 11;
    std::vector<std::unique_ptr<Lease>> kept;
    for (int step = 0; step < 12; ++step) {
      // A window of 40 blocks moving by 8: each cut overlaps the last by 32.
      auto lease = (*src)->acquire(leaves(size_t(step) * 8, 40));
      if (!lease.ok()) return 12;
      // Old leases stay while the new one fills in (stand-ins), as the viewer does.
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(120);
      while ((*lease)->pending() > 0) {
        if (std::chrono::steady_clock::now() > deadline) return 13;
        if (!(*lease)->poll().ok()) return 14;
        std::this_thread::sleep_for(std::chrono::milliseconds(5));
      }
      if (!(*lease)->check().ok()) return 15;
      kept.push_back(std::move(lease).value());
      if (kept.size() > 2) kept.erase(kept.begin(), kept.end() - 2);
    }
    return 0;
  });
  std::vector<std::unique_ptr<ChildProcess>> renderers;
  for (int k = 0; k < 2; ++k) {
    renderers.push_back(std::make_unique<ChildProcess>([&, k](int) {
      // Batches of half the capacity (and their parents), round and round the leaves.
      for (int round = 0; round < 4; ++round) {
        const size_t from = size_t(k * 100 + round * 37) % (256 - cap);
        int rc = whole_cut_client(store_, d_->socket(), leaves(from, cap / 2), 0);
        if (rc != 0) return rc;
      }
      return 0;
    }));
  }
  EXPECT_EQ(viewer.wait(std::chrono::seconds(300)), 0);
  for (auto& r : renderers) EXPECT_EQ(r->wait(std::chrono::seconds(300)), 0);
  if (HasFailure()) {
    std::string log = d_->log();
    std::fprintf(stderr, "voltreed's log (the end):\n%s\n",
                 log.substr(log.size() > 20000 ? log.size() - 20000 : 0).c_str());
  }
  EXPECT_EQ(wait_stat(*admin_, "lease_blocks", [](uint64_t v) { return v == 0; }), 0u);
  EXPECT_EQ(stat(*admin_, "waiting_requests"), 0u);
  EXPECT_EQ(d_->stop(), 0);
}

// A viewer (render/frame.cc: FramePipeline in progressive mode, as `voltree view` drives
// it) over its own connection: explicit cuts stand for what its camera selects.
struct Viewer {
  std::shared_ptr<client::Client> client;
  std::unique_ptr<client::DaemonBlockSource> source;
  std::unique_ptr<render::FramePipeline> pipeline;
  bool complete = false;

  ::testing::AssertionResult open(const std::string& socket, const Store& store) {
    auto c = client::Client::Connect(socket);
    if (!c.ok()) return ::testing::AssertionFailure() << c.status().ToString();
    client = *c;
    auto src = client::DaemonBlockSource::Open(client, store.path());
    if (!src.ok()) return ::testing::AssertionFailure() << src.status().ToString();
    source = std::move(src).value();
    return ::testing::AssertionSuccess();
  }
  // REQUIRES: the GL context current.
  ::testing::AssertionResult make_pipeline(render::GlContext& context, const Store& store) {
    auto p = render::FramePipeline::Create(context, store, *source);
    if (!p.ok()) return ::testing::AssertionFailure() << p.status().ToString();
    pipeline = std::move(p).value();
    auto tf = TransferFunction::Load("ct-bone");
    if (!tf.ok()) return ::testing::AssertionFailure() << tf.status().ToString();
    const StoreMeta& meta = store.meta();
    Status st = pipeline->set_transfer_function(tf->in_stored_units(meta.scale_slope, meta.scale_inter));
    if (!st.ok()) return ::testing::AssertionFailure() << st.ToString();
    return ::testing::AssertionSuccess();
  }
  // One progressive frame of `cut`.
  Result<render::FrameReport> frame(const std::vector<NodeId>& cut) {
    render::FrameRequest rq;
    rq.width = rq.height = 48;
    rq.cut = &cut;
    rq.progressive = true;
    auto r = pipeline->render(rq);
    if (r.ok()) complete = r->complete;
    return r;
  }
};

// Frames of each viewer's cut in turn, 10 ms apart, until every one is complete; returns
// the rounds it took, or -1 after max_rounds (or a failed frame).
int frames_until_complete(std::vector<Viewer*> viewers, const std::vector<const std::vector<NodeId>*>& cuts,
                          int max_rounds) {
  for (Viewer* v : viewers) v->complete = false;
  for (int round = 1; round <= max_rounds; ++round) {
    bool all = true;
    for (size_t i = 0; i < viewers.size(); ++i) {
      if (viewers[i]->complete) continue;
      auto r = viewers[i]->frame(*cuts[i]);
      if (!r.ok()) {
        ADD_FAILURE() << "viewer " << i << ": " << r.status().ToString();
        return -1;
      }
      all = all && r->complete;
    }
    if (all) return round;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return -1;
}

// The deadlock left open by the capacity contract: two viewers whose kept cuts together
// fill the lease capacity, each moving to a cut that needs more than is free. Both new cuts
// wait; each waits for the other's kept leases, which the viewers kept until their new cut
// was complete: as long as the cameras stayed, for good. Now a viewer whose new cut has
// received nothing for a while releases its older cuts (its base lease stays), and both
// reach complete frames. A viewer alone, whose next cut overlaps the last, never does.
TEST_F(Capacity, TwoViewersWhoseKeptCutsFillTheCapacityBothComplete) {
  start(110, 1, {"--log-level", "debug"});
  const uint32_t cap = capacity_of(110, 1);
  ASSERT_EQ(cap, 98u);
  auto context = render::GlContext::Create();
  ASSERT_TRUE(context.ok()) << context.status().ToString();
  auto store = Store::Open(store_);
  ASSERT_TRUE(store.ok());
  // Half of one z layer of leaves each (32); the base lease (levels 0 .. the visibility
  // level) is the root alone.
  const std::vector<NodeId> a0 = leaves(0, 24), a1 = leaves(0, 32), b1 = leaves(64, 32),
                            a2 = leaves(128, 32), b2 = leaves(192, 32);
  ASSERT_EQ(render::default_visibility_level(layout_), 0);
  Viewer a, b;
  ASSERT_TRUE(a.open(d_->socket(), **store));
  ASSERT_TRUE(b.open(d_->socket(), **store));
  ASSERT_TRUE(a.make_pipeline(**context, **store));
  ASSERT_TRUE(b.make_pipeline(**context, **store));

  // Alone: a0, then a1 over it. a1's overlap is resident at once, so the rule never fires
  // and a0 stands in until a1 is complete.
  ASSERT_GT(frames_until_complete({&a}, {&a0}, 3000), 0);
  auto moved = a.frame(a1);
  ASSERT_TRUE(moved.ok()) << moved.status().ToString();
  EXPECT_TRUE(moved->new_lease);
  EXPECT_EQ(moved->hits, 24);
  ASSERT_GT(frames_until_complete({&a}, {&a1}, 3000), 0);
  EXPECT_EQ(a.pipeline->stalled_releases(), 0);
  ASSERT_GT(frames_until_complete({&b}, {&b1}, 3000), 0);
  // a1 and b1: 64 leaves, the parents their rebuilds pinned, the root (the base leases):
  // a2's 32 new leaves do not fit beside them.
  const uint64_t held = stat(*admin_, "lease_blocks");
  EXPECT_GE(held, 64u);
  EXPECT_GT(held + a2.size(), cap);

  // Both move. a2 does not fit beside what is held, and b2 queues behind it: each waits,
  // holding its last cut.
  auto ra = a.frame(a2);
  ASSERT_TRUE(ra.ok()) << ra.status().ToString();
  auto rb = b.frame(b2);
  ASSERT_TRUE(rb.ok()) << rb.status().ToString();
  EXPECT_FALSE(ra->complete);
  EXPECT_FALSE(rb->complete);
  EXPECT_EQ(stat(*admin_, "waiting_requests"), 2u);
  EXPECT_EQ(stat(*admin_, "lease_blocks"), held);

  // Frame by frame, the cameras still: both complete (the rule needs kStallTime, 0.5 s).
  const int rounds = frames_until_complete({&a, &b}, {&a2, &b2}, 3000);
  EXPECT_GT(rounds, 0) << "the viewers waited for each other (waiting_requests "
                       << stat(*admin_, "waiting_requests") << ")";
  EXPECT_GE(a.pipeline->stalled_releases() + b.pipeline->stalled_releases(), 1);
  EXPECT_EQ(stat(*admin_, "waiting_requests"), 0u);
  EXPECT_LE(stat(*admin_, "lease_blocks"), cap);
  EXPECT_EQ(stat(*admin_, "failed_blocks"), 0u);
  if (HasFailure()) {
    std::string log = d_->log();
    std::fprintf(stderr, "voltreed's log (the end):\n%s\n",
                 log.substr(log.size() > 20000 ? log.size() - 20000 : 0).c_str());
  }
  a.pipeline.reset();  // with the context current
  b.pipeline.reset();
}

// What a viewer's released cuts drew goes on standing in: they are in its GPU brick pool.
// A viewer zooms in (from 4 blocks of level 2 to their 16 leaves of z layer 0) while another
// client holds nearly the whole capacity: its new cut waits, and the level-2 blocks stand in
// for it, first from their lease, then, once the stall rule released it, from the pool (a
// block only the root could stand in for before: the base lease).
TEST_F(Capacity, AViewerThatReleasedItsCutsDrawsTheirBricksFromItsPool) {
  start(100, 1);
  const uint32_t cap = capacity_of(100, 1);
  auto context = render::GlContext::Create();
  ASSERT_TRUE(context.ok()) << context.status().ToString();
  auto store = Store::Open(store_);
  ASSERT_TRUE(store.ok());
  Viewer a;
  ASSERT_TRUE(a.open(d_->socket(), **store));
  ASSERT_TRUE(a.make_pipeline(**context, **store));
  std::vector<NodeId> coarse, fine;
  for (int x = 0; x < 4; ++x) coarse.push_back(NodeId::Make(2, x, 0, 0));
  for (int y = 0; y < 2; ++y)
    for (int x = 0; x < 8; ++x) fine.push_back(NodeId::Make(3, x, y, 0));
  ASSERT_GT(frames_until_complete({&a}, {&coarse}, 3000), 0);
  // The holder: the whole z layer 2 of leaves and its ancestors, so that the 16 leaves do
  // not fit beside it.
  auto hc = client::Client::Connect(d_->socket());
  ASSERT_TRUE(hc.ok());
  auto holder_src = client::DaemonBlockSource::Open(*hc, store_);
  ASSERT_TRUE(holder_src.ok());
  auto held = (*holder_src)->acquire(leaves(128, 64));
  ASSERT_TRUE(held.ok()) << held.status().ToString();
  ASSERT_TRUE((*held)->wait_all(std::chrono::seconds(60)).ok());
  ASSERT_GT(stat(*admin_, "lease_blocks") + fine.size(), cap);

  int frames = 0;
  auto zoomed = [&]() -> ::testing::AssertionResult {
    auto r = a.frame(fine);
    if (!r.ok()) return ::testing::AssertionFailure() << r.status().ToString();
    ++frames;
    if (r->complete) return ::testing::AssertionSuccess();
    // Each level-2 block stands in for its 4 leaves of the cut; the root would for all 16.
    if (r->missing > 4 * r->stand_ins) {
      return ::testing::AssertionFailure() << "frame " << frames << ": " << r->missing << " missing, "
                                           << r->stand_ins << " stand-ins (released: "
                                           << a.pipeline->stalled_releases() << ")";
    }
    return ::testing::AssertionSuccess();
  };
  ASSERT_TRUE(zoomed());
  EXPECT_EQ(stat(*admin_, "waiting_requests"), 1u);
  // Until the stall rule released the coarse cut, and 20 frames after.
  for (int after = 0; after < 20 && frames < 3000;) {
    ASSERT_TRUE(zoomed());
    if (a.pipeline->stalled_releases() > 0) ++after;
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  EXPECT_EQ(a.pipeline->stalled_releases(), 1);
  EXPECT_FALSE(a.complete);
  held.value().reset();  // room: the zoomed cut comes
  for (; !a.complete && frames < 6000; std::this_thread::sleep_for(std::chrono::milliseconds(10))) {
    ASSERT_TRUE(zoomed());
  }
  EXPECT_TRUE(a.complete);
  a.pipeline.reset();  // with the context current
}

// Leases that cannot lie: the daemon closes a connection (a protocol error here), drops its
// pins, and reuses its slots for another client. The lost lease says so, and every view
// whose slot was reused fails its check instead of handing out another block's bytes.
TEST_F(Capacity, ASlotReusedUnderALostLeaseIsReportedNeverRead) {
  start(40, 1);  // capacity 32
  auto c = client::Client::Connect(d_->socket());
  ASSERT_TRUE(c.ok());
  auto src = client::DaemonBlockSource::Open(*c, store_);
  ASSERT_TRUE(src.ok());
  auto lease = (*src)->acquire(leaves(0, 20));
  ASSERT_TRUE(lease.ok());
  ASSERT_TRUE((*lease)->wait_all(std::chrono::seconds(60)).ok());
  ASSERT_TRUE((*lease)->check().ok());
  const std::vector<BlockView> views = (*lease)->ready();
  for (const BlockView& v : views) {
    ASSERT_NE(v.generation, nullptr);
    EXPECT_EQ(v.expected_generation % 2, 0u) << "even: filled";
    EXPECT_TRUE(v.intact());
  }
  // A frame with a bad type: the daemon closes the connection and drops the lease's pins.
  std::vector<uint8_t> bad(client::wire::kFrameHeaderBytes, 0);
  bad[4] = 200;
  ASSERT_TRUE((*c)->send_raw_for_test(bad).ok());
  EXPECT_EQ(wait_stat(*admin_, "leases", [](uint64_t v) { return v == 0; }), 0u);
  // The lease reports the loss (poll reads the daemon's error, then the close).
  auto polled = (*lease)->poll();
  EXPECT_FALSE(polled.ok());
  Status lost = (*lease)->check();
  EXPECT_EQ(lost.code(), Status::Code::kUnavailable) << lost.ToString();
  EXPECT_FALSE((*lease)->wait_all(std::chrono::seconds(1)).ok());

  // Another client fills the cache: the lost lease's slots are reused.
  auto other = client::Client::Connect(d_->socket());
  ASSERT_TRUE(other.ok());
  auto osrc = client::DaemonBlockSource::Open(*other, store_);
  ASSERT_TRUE(osrc.ok());
  // As many leaves of another subtree as fit with their ancestors (the root is resident,
  // and counted): they evict the lost lease's unpinned ancestors, then its leaves.
  size_t n = 0;
  while (n + 1 + ancestors_of(layout_, leaves(128, n + 1)) <= capacity_of(40, 1)) ++n;
  ASSERT_GE(n, 20u);
  auto olease = (*osrc)->acquire(leaves(128, n));
  ASSERT_TRUE(olease.ok());
  ASSERT_TRUE((*olease)->wait_all(std::chrono::seconds(60)).ok());

  auto store = Store::Open(store_);
  ASSERT_TRUE(store.ok());
  Reconstructor rec(**store);
  std::vector<uint8_t> want(rec.block_bytes()), got(rec.block_bytes());
  int reused = 0;
  for (const BlockView& v : views) {
    Status s = copy_block(v, got.data(), got.size());
    if (!s.ok()) {
      ++reused;
      EXPECT_FALSE(v.intact());
      EXPECT_EQ(s.code(), Status::Code::kUnavailable);
      EXPECT_NE(s.message().find(v.id.ToString()), std::string::npos) << s.ToString();
      continue;
    }
    // Not reused (yet): still the block's bytes.
    ASSERT_TRUE(rec.reconstruct(v.id, want.data()).ok());
    EXPECT_EQ(got, want) << v.id.ToString();
  }
  EXPECT_GE(reused, 1) << n << " new leaves in 40 slots must evict some of the 20";
}

}  // namespace
}  // namespace voltree
