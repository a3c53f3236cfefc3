// voltree warm, voltree stat and voltree render against a real daemon, and without one.
#include <gtest/gtest.h>

#include <filesystem>
#include <nlohmann/json.hpp>

#include "integration/daemon_harness.h"

namespace voltree {
namespace {

using namespace testing_daemon;

TEST(Tools, WarmThenStat) {
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  TempDir dir;
  DaemonProcess d(dir, {"--mem", "64M", "--disk", "0", store});
  ASSERT_TRUE(d.wait_ready());
  int rc = 0;
  auto out = capture(voltree_bin() + " warm " + store + " --socket " + d.socket() +
                         " --levels 0-2 --json",
                     &rc);
  ASSERT_EQ(rc, 0) << out;
  auto j = nlohmann::json::parse(out);
  EXPECT_EQ(j["blocks"], 37);
  EXPECT_EQ(j["rebuilt"], 37);
  EXPECT_EQ(j["resident_blocks"], 37);

  // Recorded cuts: ids as ToString prints them, or raw; an id repeated within a cut is
  // acquired once, and said so.
  {
    std::FILE* f = std::fopen((dir / "cuts.txt").c_str(), "w");
    std::fprintf(f, "# two cuts\nL0(0,0,0) L1(1,0,0), L2(0,0,0) L1(1,0,0)\n%llu\n",
                 static_cast<unsigned long long>(NodeId::Make(3, 7, 7, 3).raw()));
    std::fclose(f);
  }
  out = capture(voltree_bin() + " warm " + store + " --socket " + d.socket() + " --cuts " +
                    (dir / "cuts.txt") + " --json 2>" + (dir / "warm.err"),
                &rc);
  ASSERT_EQ(rc, 0) << out;
  j = nlohmann::json::parse(out);
  EXPECT_EQ(j["cuts"], 2);
  EXPECT_EQ(j["blocks"], 4);
  EXPECT_EQ(j["repeated_ids"], 1);
  EXPECT_NE(capture("cat " + (dir / "warm.err"), &rc).find("1 repeated id within a cut, acquired once"),
            std::string::npos);
  EXPECT_EQ(j["already_resident"], 3);
  EXPECT_EQ(j["rebuilt"], 1);

  out = capture(voltree_bin() + " stat --socket " + d.socket() + " --json", &rc);
  ASSERT_EQ(rc, 0) << out;
  j = nlohmann::json::parse(out);
  for (const char* k : {"resident_blocks", "pinned_blocks", "ram_hits", "disk_hits", "misses",
                        "evictions", "spilled_blocks", "clients"}) {
    EXPECT_TRUE(j.contains(k)) << k;
  }
  EXPECT_EQ(j["resident_blocks"], 38);
  EXPECT_EQ(j["pinned_blocks"], 0);
  EXPECT_EQ(j["misses"], 38);
  EXPECT_EQ(j["ram_hits"], 3);
  EXPECT_EQ(j["clients"], 1) << "the stat command itself";

  out = capture(voltree_bin() + " stat --socket " + d.socket(), &rc);
  EXPECT_EQ(rc, 0);
  EXPECT_NE(out.find("resident_blocks"), std::string::npos);
}

// A viewer with visibility on publishes its cut's visibility to the daemon (issue 6); one
// with --no-visibility does not.
TEST(Tools, RenderPublishesItsVisibility) {
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  TempDir dir;
  DaemonProcess d(dir, {"--mem", "64M", "--disk", "0", store});
  ASSERT_TRUE(d.wait_ready());
  auto c = client::Client::Connect(d.socket());
  ASSERT_TRUE(c.ok());
  EXPECT_EQ(stat(**c, "visibility_updates"), 0u);
  int rc = 0;
  const std::string render = voltree_bin() + " render " + store + " --socket " + d.socket() +
                             " --tf ct-bone --budget 30 --size 96x96 --json -o ";
  auto out = capture(render + (dir / "a.png"), &rc);
  ASSERT_EQ(rc, 0) << out;
  auto j = nlohmann::json::parse(out);
  EXPECT_EQ(j["source"], "daemon");
  // Sent before the render exited; the daemon may read it after our stats request.
  EXPECT_EQ(wait_stat(**c, "visibility_updates", [](uint64_t v) { return v >= 1; }), 1u);
  out = capture(render + (dir / "b.png") + " --no-visibility", &rc);
  ASSERT_EQ(rc, 0) << out;
  EXPECT_EQ(stat(**c, "visibility_updates"), 1u);
  EXPECT_EQ(stat(**c, "protocol_errors"), 0u);
}

// Issue 16 item 1: a cut larger than the daemon's cache (refused before: "a cut of N blocks
// does not fit the cache") is streamed through it in front-to-back parts, and its image is
// the one a daemon large enough for one part draws.
TEST(Tools, RenderStreamsACutLargerThanTheDaemonsCache) {
  const std::string store = ct_store(16);  // 1,792 leaves
  ASSERT_FALSE(store.empty());
  TempDir dir;
  constexpr uint64_t kCt16BlockBytes = 18 * 18 * 18 * 2;
  DaemonProcess small(dir, {"--mem", mem_for_slots(400, kCt16BlockBytes), "--disk", "0", store}, "small");
  DaemonProcess large(dir, {"--mem", "128M", "--disk", "0", store}, "large");
  ASSERT_TRUE(small.wait_ready());
  ASSERT_TRUE(large.wait_ready());
  auto render = [&](const DaemonProcess& d, const std::string& png) {
    int rc = 0;
    const std::string out = capture(voltree_bin() + " render " + store + " --socket " + d.socket() +
                                        " --tf ct-bone --budget 0 --size 128x128 --json -o " + png,
                                    &rc);
    EXPECT_EQ(rc, 0) << out;
    return rc == 0 ? nlohmann::json::parse(out) : nlohmann::json::object();
  };
  const nlohmann::json streamed = render(small, dir / "streamed.png");
  const nlohmann::json whole = render(large, dir / "whole.png");
  ASSERT_FALSE(streamed.empty());
  ASSERT_FALSE(whole.empty());
  EXPECT_EQ(streamed["source"], "daemon");
  EXPECT_EQ(streamed["blocks"], 1792);
  EXPECT_EQ(whole["blocks"], 1792);
  EXPECT_EQ(whole["batches"], 1);
  // About 400 slots: parts of at most half of three quarters of the connection's share
  // (DaemonBlockSource::max_batch_blocks), which is at most the slots: 150 blocks.
  EXPECT_GE(streamed["batches"].get<int>(), 1792 / 150);
  EXPECT_EQ(streamed["drawn"], whole["drawn"]);

  int rc = 0;
  const std::string diff =
      capture(voltree_bin() + " diff " + (dir / "streamed.png") + " " + (dir / "whole.png") + " --json", &rc);
  ASSERT_EQ(rc, 0) << diff;
  const auto d = nlohmann::json::parse(diff);
  EXPECT_LE(d["pct_ge_6"].get<double>(), 0.1) << diff;
  EXPECT_LT(d["max"].get<double>(), 2.0) << diff;

  auto c = client::Client::Connect(small.socket());
  ASSERT_TRUE(c.ok());
  EXPECT_EQ(stat(**c, "protocol_errors"), 0u);
}

TEST(Tools, ErrorsAreOneLineAndUsageErrorsExitTwo) {
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  TempDir dir;
  int rc = 0;
  auto out = capture(voltree_bin() + " stat --socket " + (dir / "none.sock") + " 2>&1", &rc);
  EXPECT_EQ(rc, 1);
  EXPECT_EQ(std::count(out.begin(), out.end(), '\n'), 1) << out;
  EXPECT_NE(out.find("no voltreed"), std::string::npos) << out;

  DaemonProcess d(dir, {"--mem", "64M", "--disk", "0", store});
  ASSERT_TRUE(d.wait_ready());
  out = capture(voltree_bin() + " warm " + store + " --socket " + d.socket() +
                    " --levels 3-1 2>&1",
                &rc);
  EXPECT_EQ(rc, 2) << out;
  // Well formed, past the store's levels: a failure, as export --level and hist --level say it.
  out = capture(voltree_bin() + " warm " + store + " --socket " + d.socket() + " --levels 0-9 2>&1", &rc);
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find("the store has levels 0-3"), std::string::npos) << out;
  out = capture(voltree_bin() + " warm " + (dir / "other.voltree") + " --socket " +
                    d.socket() + " 2>&1",
                &rc);
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find("does not serve"), std::string::npos) << out;
  // A relative store path works (the client sends it resolved).
  {
    auto parent = std::filesystem::path(store).parent_path();
    out = capture("cd " + parent.string() + " && " + voltree_bin() + " warm " +
                      std::filesystem::path(store).filename().string() + " --levels 0 --socket " +
                      d.socket() + " --json",
                  &rc);
    EXPECT_EQ(rc, 0) << out;
  }
  // A second daemon on the same socket refuses to start; the first goes on.
  out = capture(voltreed_bin() + " --socket " + d.socket() + " --mem 64M --disk 0 " + store +
                    " 2>&1",
                &rc);
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find("is taken: a program listens on it (another voltreed"), std::string::npos) << out;
  EXPECT_EQ(out.find("pre-faulted"), std::string::npos) << "refused before its heap and segment: " << out;
  EXPECT_TRUE(d.running());
  EXPECT_TRUE(client::Client::Connect(d.socket()).ok());
  out = capture(voltree_bin() + " warm --help", &rc);
  EXPECT_EQ(rc, 0);
  out = capture(voltreed_bin() + " --help", &rc);
  EXPECT_EQ(rc, 0);
  EXPECT_NE(out.find("--spill-dir"), std::string::npos);
  out = capture(voltreed_bin() + " --mem lots " + store + " 2>&1", &rc);
  EXPECT_EQ(rc, 2) << out;
}

}  // namespace
}  // namespace voltree
