// voltree verify on a whole store, then on copies with one value damaged; voltree info's
// sizes against the file on disk.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>

#include "integration/daemon_harness.h"
#include "storage/store.h"

namespace voltree {
namespace {

using namespace testing_daemon;

std::string read_file(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

// Flips one byte in the middle of the first occurrence of `needle` in `file`.
bool damage(const std::string& file, const std::string& needle) {
  std::string bytes = read_file(file);
  const size_t at = bytes.find(needle);
  if (at == std::string::npos || bytes.find(needle, at + 1) != std::string::npos) return false;
  std::fstream f(file, std::ios::in | std::ios::out | std::ios::binary);
  f.seekp(static_cast<std::streamoff>(at + needle.size() / 2));
  const char c = static_cast<char>(bytes[at + needle.size() / 2] ^ 0x5a);
  f.write(&c, 1);
  return static_cast<bool>(f);
}

// A copy of the CT store with the coded coefficients of its first non-constant node of
// `level` (over 2000 bytes) damaged in data.mdb; *victim names the node.
::testing::AssertionResult damaged_copy(const std::string& copy, int level, NodeId* victim) {
  std::filesystem::copy(ct_store(32), copy, std::filesystem::copy_options::recursive);
  std::string coded;
  {
    auto s = Store::Open(copy);
    if (!s.ok()) return ::testing::AssertionFailure() << s.status().ToString();
    const Layout& L = (*s)->layout();
    for (NodeId n : L.level_nodes(level < 0 ? L.leaf_level() : level)) {
      auto r = (*s)->node(n);
      if (!r.ok() || r->is_constant() || r->coef_bytes < 2000) continue;
      auto c = (*s)->coefficients(n);
      if (!c.ok()) return ::testing::AssertionFailure() << c.status().ToString();
      *victim = n;
      coded = *c;
      break;
    }
  }
  if (coded.empty()) return ::testing::AssertionFailure() << "no node to damage";
  if (!damage(copy + "/data.mdb", coded.substr(coded.size() / 2 - 32, 64)))
    return ::testing::AssertionFailure() << "its bytes are not in data.mdb once";
  return ::testing::AssertionSuccess();
}

TEST(Verify, AWholeStoreIsOk) {
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  int rc = 0;
  auto out = capture(voltree_bin() + " verify -q --json " + store, &rc);
  ASSERT_EQ(rc, 0) << out;
  auto j = nlohmann::json::parse(out);
  EXPECT_TRUE(j["ok"].get<bool>());
  EXPECT_EQ(j["nodes"], 293);
  EXPECT_EQ(j["records"], 293);
  EXPECT_EQ(j["problem_count"], 0);
  EXPECT_GT(j["decoded"].get<int64_t>(), 0);
  out = capture(voltree_bin() + " verify -q " + store, &rc);
  EXPECT_EQ(rc, 0);
  EXPECT_NE(out.find(": OK"), std::string::npos) << out;
}

// A store that does not open is a verdict too: --json prints it (ok false) on stdout.
TEST(Verify, AStoreThatDoesNotOpenIsStillOneJsonObject) {
  TempDir dir;
  std::filesystem::create_directories(dir / "bad.voltree");
  { std::ofstream f(dir / "bad.voltree/data.mdb", std::ios::binary); f << std::string(100, 'x'); }
  int rc = 0;
  auto out = capture(voltree_bin() + " verify -q --json " + (dir / "bad.voltree") + " 2>/dev/null", &rc);
  EXPECT_EQ(rc, 1) << out;
  auto j = nlohmann::json::parse(out);
  EXPECT_FALSE(j["ok"].get<bool>());
  EXPECT_FALSE(j["opened"].get<bool>());
  EXPECT_FALSE(j["error"].get<std::string>().empty());
}

TEST(Verify, ADamagedCoefficientIsFoundAndNamed) {
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  TempDir dir;
  const std::string copy = dir / "ct.voltree";
  // A leaf's coded coefficients, as they lie in data.mdb.
  NodeId victim;
  ASSERT_TRUE(damaged_copy(copy, -1, &victim));
  // info reads the records only: still cheap and still fine.
  int rc = 0;
  capture(voltree_bin() + " info " + copy + " > /dev/null", &rc);
  EXPECT_EQ(rc, 0);
  auto out = capture(voltree_bin() + " verify -q --json " + copy, &rc);
  EXPECT_EQ(rc, 1) << out;
  auto j = nlohmann::json::parse(out);
  EXPECT_FALSE(j["ok"].get<bool>());
  EXPECT_GE(j["problem_count"].get<int>(), 1);
  ASSERT_FALSE(j["problems"].empty());
  EXPECT_NE(j["problems"][0].get<std::string>().find(victim.ToString()), std::string::npos) << j.dump();
  // Text mode: the problems on stderr, nothing on stdout, exit 1.
  out = capture(voltree_bin() + " verify -q " + copy + " 2>&1", &rc);
  EXPECT_EQ(rc, 1);
  EXPECT_NE(out.find("damaged"), std::string::npos) << out;
}

TEST(Info, TheFileOnDiskComesFirst) {
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  int rc = 0;
  auto j = nlohmann::json::parse(capture(voltree_bin() + " info --json " + store, &rc));
  ASSERT_EQ(rc, 0);
  // The data file and the per-node summary beside it (storage/node_summary.h).
  const auto summary = static_cast<int64_t>(std::filesystem::file_size(store + "/summary"));
  const auto file = static_cast<int64_t>(std::filesystem::file_size(store + "/data.mdb")) + summary;
  EXPECT_EQ(j["file_bytes"].get<int64_t>(), file);
  EXPECT_EQ(j["summary_bytes"].get<int64_t>(), summary);
  EXPECT_NEAR(j["file_ratio"].get<double>(), double(j["raw_bytes"].get<int64_t>()) / file, 1e-9);
  EXPECT_EQ(j["container_bytes"].get<int64_t>(),
            file - j["stored_bytes"].get<int64_t>() - j["table_bytes"].get<int64_t>() -
                j["record_bytes"].get<int64_t>() - summary);
  EXPECT_LT(j["file_ratio"].get<double>(), j["coefficient_ratio"].get<double>());
  const std::string text = capture(voltree_bin() + " info " + store, &rc);
  const size_t disk = text.find("on disk"), coef = text.find("coefficients");
  ASSERT_NE(disk, std::string::npos) << text;
  ASSERT_NE(coef, std::string::npos) << text;
  EXPECT_LT(disk, coef) << "the file's size and ratio come first";
}

}  // namespace
}  // namespace voltree

namespace voltree {
namespace {

// One damaged inner node: verify reports its subtree as lost (rebuilt from it) and, as
// served with a clamped apron, exactly the blocks next to a lost one at the same level.
TEST(Verify, ADamagedInnerNodeLosesItsSubtreeAndClampsItsNeighbours) {
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  TempDir dir;
  const std::string copy = dir / "ct.voltree";
  auto opened = Store::Open(store);
  ASSERT_TRUE(opened.ok());
  const auto layout = std::make_unique<Layout>((*opened)->layout());
  NodeId victim;
  ASSERT_TRUE(damaged_copy(copy, layout->leaf_level() - 1, &victim));

  // The expected loss from the layout alone.
  std::set<uint64_t> lost{victim.raw()}, clamped;
  std::vector<NodeId> frontier{victim};
  for (int l = victim.level(); l < layout->levels(); ++l) {
    std::vector<NodeId> next;
    for (NodeId n : frontier) {
      NodeId kids[8];
      const int k = l + 1 < layout->levels() ? layout->children(n, kids) : 0;
      for (int i = 0; i < k; ++i) lost.insert(kids[i].raw()), next.push_back(kids[i]);
    }
    for (NodeId m : layout->level_nodes(l)) {
      if (lost.count(m.raw())) continue;
      for (NodeId n : frontier) {
        const Int3 a = m.position(), b = n.position();
        if (std::abs(a.x - b.x) <= 1 && std::abs(a.y - b.y) <= 1 && std::abs(a.z - b.z) <= 1) clamped.insert(m.raw());
      }
    }
    frontier = next;
  }

  int rc = 0;
  auto out = capture(voltree_bin() + " verify -q --json --max-problems 1000 " + copy, &rc);
  EXPECT_EQ(rc, 1) << out;
  auto j = nlohmann::json::parse(out);
  EXPECT_EQ(j["lost_nodes"].get<size_t>(), lost.size()) << j.dump();
  EXPECT_EQ(j["clamped_apron_nodes"].get<size_t>(), clamped.size()) << j.dump();
  std::set<std::string> named, expected;
  for (const auto& n : j["clamped_apron"]) named.insert(n.get<std::string>());
  for (uint64_t raw : clamped) expected.insert(NodeId(raw).ToString());
  EXPECT_EQ(named, expected);
  out = capture(voltree_bin() + " verify -q " + copy + " 2>&1", &rc);
  EXPECT_NE(out.find(std::to_string(lost.size()) + " nodes cannot be rebuilt"), std::string::npos) << out;
}

// A damaged block does not stop `voltree render` (it refused the whole store before): the
// block is drawn by its parent, one level coarser, with or without a daemon, and the command
// says which block and where to look.
TEST(Verify, RenderDrawsADamagedBlockFromItsParent) {
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  TempDir dir;
  const std::string copy = dir / "ct.voltree";
  NodeId victim;
  ASSERT_TRUE(damaged_copy(copy, -1, &victim));
  const std::string args = " --tf ct-bone --budget 0 --size 128x128 --json -o ";
  struct Ran {
    int rc = 0;
    nlohmann::json j;
    std::string err;
  };
  auto render = [&](const std::string& s, const std::string& socket, const std::string& png) {
    Ran r;
    const std::string err_file = dir / (png + ".err");
    // No --socket: the default, which is none here (VOLTREE_SOCKET), means local reconstruction.
    const std::string where = socket.empty() ? "VOLTREE_SOCKET=" + (dir / "none.sock") + " " : "";
    const std::string to = socket.empty() ? "" : " --socket " + socket;
    const std::string out =
        capture(where + voltree_bin() + " render " + s + to + args + (dir / png) + " 2>" + err_file, &r.rc);
    r.err = read_file(err_file);
    if (r.rc == 0) r.j = nlohmann::json::parse(out);
    return r;
  };
  const std::string no_daemon;
  const Ran clean = render(store, no_daemon, "clean.png");
  ASSERT_EQ(clean.rc, 0) << clean.err;
  EXPECT_EQ(clean.j["damaged"], 0);
  EXPECT_EQ(clean.err, "");

  const Ran local = render(copy, no_daemon, "local.png");
  ASSERT_EQ(local.rc, 0) << local.err;
  EXPECT_EQ(local.j["source"], "local");
  // The victim's siblings give way to their parent with it: up to 8 leaves drawn as one.
  const int replaced = local.j["damaged"].get<int>();
  EXPECT_GE(replaced, 1);
  EXPECT_LE(replaced, 8);
  EXPECT_EQ(local.j["blocks"].get<int>(), clean.j["blocks"].get<int>() - replaced + 1);
  EXPECT_NE(local.err.find("warning: 1 block of " + copy + " cannot be rebuilt; the block above is drawn in its place, one level coarser: " +
                           victim.ToString() + " could not be rebuilt"),
            std::string::npos)
      << local.err;
  EXPECT_NE(local.err.find(victim.ToString()), std::string::npos) << local.err;
  EXPECT_NE(local.err.find("voltree verify"), std::string::npos) << local.err;

  DaemonProcess d(dir, {"--mem", "64M", "--disk", "0", copy});
  ASSERT_TRUE(d.wait_ready());
  const Ran daemon = render(copy, d.socket(), "daemon.png");
  ASSERT_EQ(daemon.rc, 0) << daemon.err;
  EXPECT_EQ(daemon.j["source"], "daemon");
  EXPECT_EQ(daemon.j["damaged"], replaced);
  EXPECT_EQ(daemon.j["blocks"], local.j["blocks"]);
  EXPECT_NE(daemon.err.find(victim.ToString()), std::string::npos) << daemon.err;
  EXPECT_TRUE(d.running());

  // The images: the daemon's is the local one; both are the clean one but in the coarser
  // region (8 of the 256 leaves, drawn as their parent).
  int rc = 0;
  auto diff = [&](const std::string& a, const std::string& b) {
    const std::string out = capture(voltree_bin() + " diff " + (dir / a) + " " + (dir / b) + " --json", &rc);
    EXPECT_EQ(rc, 0) << out;
    return rc == 0 ? nlohmann::json::parse(out) : nlohmann::json::object();
  };
  const nlohmann::json same = diff("local.png", "daemon.png");
  EXPECT_LT(same.value("max", 99.0), 2.0) << same.dump();
  const nlohmann::json near = diff("clean.png", "local.png");
  std::printf("%s damaged: %d leaves gave way to its parent; against the undamaged image %.2f%% of pixels "
              "with dE >= 6\n",
              victim.ToString().c_str(), replaced, near.value("pct_ge_6", 100.0));
  EXPECT_LE(near.value("pct_ge_6", 100.0), 2.0) << near.dump();
}

}  // namespace
}  // namespace voltree
