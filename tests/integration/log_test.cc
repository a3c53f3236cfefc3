// voltreed --log FILE: every line is in the file as it happens (read while the daemon runs,
// and after kill -9), refusals included.
#include <gtest/gtest.h>

#include <fstream>
#include <sstream>

#include "client/daemon_block_source.h"
#include "integration/daemon_harness.h"

namespace voltree {
namespace {

using namespace testing_daemon;

std::string slurp(const std::string& p) {
  std::ifstream f(p);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

TEST(DaemonLog, EveryLineIsInTheFileAtOnceAndSurvivesKill9) {
  const std::string a = ct_store(32), b = ct_store(16);
  ASSERT_FALSE(a.empty() || b.empty());
  TempDir dir;
  const std::string log = dir / "voltreed.log";
  DaemonProcess d(dir, {"--mem", "64M", "--disk", "0", "--log", log, a});
  ASSERT_TRUE(d.wait_ready());
  const std::string started = slurp(log);
  EXPECT_FALSE(started.empty()) << "nothing in --log while the daemon runs";

  // A request the daemon refuses: a store it does not serve.
  {
    auto c = client::Client::Connect(d.socket());
    ASSERT_TRUE(c.ok()) << c.status().ToString();
    auto src = client::DaemonBlockSource::Open(*c, b);
    EXPECT_FALSE(src.ok());
  }
  std::string after;
  for (int i = 0; i < 100 && after.find("refused") == std::string::npos; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    after = slurp(log);
  }
  EXPECT_NE(after.find("refused"), std::string::npos) << after;
  EXPECT_NE(after.find("does not serve"), std::string::npos) << after;

  ::kill(d.pid(), SIGKILL);
  for (int i = 0; i < 200 && d.running(); ++i) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  EXPECT_EQ(slurp(log), after) << "the lines before kill -9 are all there";
}

}  // namespace
}  // namespace voltree
