// Several viewer processes on one daemon: overlapping cuts, identical bytes, equal to
// direct reconstruction; acquire answers at once and rebuilds in the clients' priority
// order; the visibility board prefetches children of visible blocks.
#include <gtest/gtest.h>

#include <cstring>
#include <map>
#include <set>

#include "client/daemon_block_source.h"
#include "integration/daemon_harness.h"
#include "storage/reconstruct.h"
#include "storage/store.h"

namespace voltree {
namespace {

using namespace testing_daemon;

constexpr uint64_t kCtBlockBytes = 34 * 34 * 34 * 2;

std::vector<NodeId> all_nodes(const Layout& L) {
  std::vector<NodeId> v;
  for (int l = 0; l < L.levels(); ++l) {
    auto n = L.level_nodes(l);
    v.insert(v.end(), n.begin(), n.end());
  }
  return v;
}

struct Record {
  uint64_t node;
  uint64_t hash;
};

// A viewer: acquires its cut through the daemon's BlockSource, checks every block against
// its own direct reconstruction, and reports (node, hash) pairs. Exit code: 0 all good,
// 2 a block missing, 3 a block different from direct reconstruction.
int viewer(int fd, const std::string& store_path, const std::string& socket,
           const std::vector<NodeId>& cut) {
  auto c = client::Client::Connect(socket);
  if (!c.ok()) return 10;
  auto src = client::DaemonBlockSource::Open(*c, store_path);
  if (!src.ok()) return 11;
  auto lease = (*src)->acquire(cut);
  if (!lease.ok()) return 12;
  if (!(*lease)->wait_all(std::chrono::seconds(60)).ok()) return 13;
  const auto& views = (*lease)->ready();
  if (views.size() != cut.size()) return 2;
  auto store = Store::Open(store_path);
  if (!store.ok()) return 14;
  Reconstructor rec(**store);
  std::vector<uint8_t> want(rec.block_bytes());
  int rc = 0;
  for (const BlockView& v : views) {
    if (!rec.reconstruct(v.id, want.data()).ok()) return 15;
    if (std::memcmp(v.voxels, want.data(), want.size()) != 0) rc = 3;
    if (v.world_box.lo != (*store)->layout().world_box(v.id).lo ||
        v.world_box.hi != (*store)->layout().world_box(v.id).hi ||
        v.dims != (*store)->layout().apron_dims() || v.level != v.id.level()) {
      rc = 4;
    }
    Record r{v.id.raw(), fnv1a(v.voxels, want.size())};
    write_all(fd, &r, sizeof(r));
  }
  return rc;
}

TEST(MultiClient, OverlappingCutsGetIdenticalBytesEqualToReconstruction) {
  const std::string store_path = ct_store(32);
  ASSERT_FALSE(store_path.empty());
  TempDir dir;
  DaemonProcess d(dir, {"--mem", mem_for_slots(400, kCtBlockBytes), "--disk", "0", "--workers",
                        "2", store_path});
  ASSERT_TRUE(d.wait_ready());

  auto store = Store::Open(store_path);
  ASSERT_TRUE(store.ok());
  const auto nodes = all_nodes((*store)->layout());
  ASSERT_EQ(nodes.size(), 293u);
  // Four viewers whose cuts overlap by half, in different orders.
  std::vector<std::vector<NodeId>> cuts;
  for (int k = 0; k < 4; ++k) {
    std::vector<NodeId> cut(nodes.begin() + k * 58, nodes.begin() + k * 58 + 118);
    if (k % 2) std::reverse(cut.begin(), cut.end());
    cuts.push_back(cut);
  }
  std::vector<std::unique_ptr<ChildProcess>> kids;
  for (const auto& cut : cuts) {
    kids.push_back(std::make_unique<ChildProcess>(
        [&](int fd) { return viewer(fd, store_path, d.socket(), cut); }));
  }
  std::map<uint64_t, std::set<uint64_t>> hashes;
  for (size_t k = 0; k < kids.size(); ++k) {
    std::string data = kids[k]->read_all(std::chrono::seconds(90));
    EXPECT_EQ(kids[k]->wait(std::chrono::seconds(30)), 0) << "viewer " << k;
    ASSERT_EQ(data.size(), cuts[k].size() * sizeof(Record)) << "viewer " << k;
    for (size_t i = 0; i < cuts[k].size(); ++i) {
      Record r;
      std::memcpy(&r, data.data() + i * sizeof(r), sizeof(r));
      hashes[r.node].insert(r.hash);
    }
  }
  // Every node any viewer got has one hash across the viewers, the direct one.
  Reconstructor rec(**store);
  std::vector<uint8_t> want(rec.block_bytes());
  size_t shared = 0;
  for (const auto& [node, hs] : hashes) {
    EXPECT_EQ(hs.size(), 1u) << NodeId(node).ToString();
    ASSERT_TRUE(rec.reconstruct(NodeId(node), want.data()).ok());
    EXPECT_EQ(*hs.begin(), fnv1a(want.data(), want.size())) << NodeId(node).ToString();
    ++shared;
  }
  EXPECT_EQ(shared, 58u * 3 + 118u);

  auto c = client::Client::Connect(d.socket());
  ASSERT_TRUE(c.ok());
  EXPECT_LE(stat(**c, "reconstructed_blocks"), 293u) << "each block rebuilt at most once";
  EXPECT_EQ(stat(**c, "ram_hits") + stat(**c, "misses"), 4u * 118u);
  EXPECT_EQ(wait_stat(**c, "pinned_blocks", [](uint64_t v) { return v == 0; }), 0u)
      << "the viewers exited: their pins are gone";
  EXPECT_EQ(stat(**c, "failed_blocks"), 0u);
  EXPECT_EQ(d.stop(), 0);
}

TEST(MultiClient, AcquireAnswersAtOnceAndRebuildsInPriorityOrder) {
  const std::string store_path = ct_store(32);
  ASSERT_FALSE(store_path.empty());
  TempDir dir;
  DaemonProcess d(dir, {"--mem", mem_for_slots(400, kCtBlockBytes), "--disk", "0", "--workers",
                        "1", "--no-prefetch", store_path});
  ASSERT_TRUE(d.wait_ready());
  ASSERT_EQ(run(voltree_bin() + " warm " + store_path + " --socket " + d.socket() +
                " --levels 0-2 -q > /dev/null"),
            0);
  auto c = client::Client::Connect(d.socket());
  ASSERT_TRUE(c.ok());
  auto info = (*c)->open(store_path);
  ASSERT_TRUE(info.ok()) << info.status().ToString();
  Layout L(info->dims, info->block);
  auto leaves = L.level_nodes(3);
  std::vector<client::wire::CutEntry> cut;
  for (uint32_t i = 0; i < 40; ++i) cut.push_back({leaves[i].raw(), static_cast<float>(i)});
  auto a = (*c)->acquire(info->id, cut.data(), static_cast<uint32_t>(cut.size()));
  ASSERT_TRUE(a.ok()) << a.status().ToString();
  EXPECT_EQ(a->pending, 40u) << "answered before any rebuild";
  EXPECT_TRUE(a->ready.empty());
  std::vector<client::wire::ReadyEntry> got;
  auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while (got.size() < 40 && std::chrono::steady_clock::now() < deadline) {
    ASSERT_TRUE((*c)->take_ready(a->lease, &got, std::chrono::milliseconds(200)).ok());
  }
  ASSERT_EQ(got.size(), 40u);
  for (size_t k = 0; k < got.size(); ++k) {
    EXPECT_EQ(got[k].status, 0u);
    EXPECT_EQ(got[k].index, 39u - k) << "highest priority first";
  }
  EXPECT_EQ(d.stop(), 0);
}

TEST(MultiClient, VisibleBlocksHaveTheirChildrenPrefetched) {
  const std::string store_path = ct_store(32);
  ASSERT_FALSE(store_path.empty());
  TempDir dir;
  DaemonProcess d(dir, {"--mem", mem_for_slots(400, kCtBlockBytes), "--disk", "0", store_path});
  ASSERT_TRUE(d.wait_ready());
  auto c = client::Client::Connect(d.socket());
  ASSERT_TRUE(c.ok());
  auto src = client::DaemonBlockSource::Open(*c, store_path);
  ASSERT_TRUE(src.ok());
  Layout L((*src)->dataset().dims, (*src)->dataset().block);
  auto l2 = L.level_nodes(2);
  std::vector<NodeId> cut(l2.begin(), l2.begin() + 4);
  auto lease = (*src)->acquire(cut);
  ASSERT_TRUE(lease.ok());
  ASSERT_TRUE((*lease)->wait_all(std::chrono::seconds(30)).ok());
  // The viewer sees two of its four blocks.
  ASSERT_TRUE((*src)->publish_visibility({{cut[0], 0.9f}, {cut[1], 0.4f}, {cut[2], 0.0f}}).ok());
  EXPECT_GE(wait_stat(**c, "prefetched_blocks", [](uint64_t v) { return v >= 16; }), 16u);
  // The children of the visible blocks answer at once; those of the hidden ones do not.
  std::vector<NodeId> visible_kids, hidden_kids;
  for (int i = 0; i < 4; ++i) {
    NodeId k[8];
    int n = L.children(cut[i], k);
    (i < 2 ? visible_kids : hidden_kids).insert((i < 2 ? visible_kids : hidden_kids).end(), k, k + n);
  }
  auto v = (*src)->acquire(visible_kids);
  ASSERT_TRUE(v.ok());
  EXPECT_EQ((*v)->ready().size(), visible_kids.size());
  auto h = (*src)->acquire(hidden_kids);
  ASSERT_TRUE(h.ok());
  EXPECT_EQ((*h)->ready().size(), 0u);
  ASSERT_TRUE((*h)->wait_all(std::chrono::seconds(30)).ok());
}

}  // namespace
}  // namespace voltree
