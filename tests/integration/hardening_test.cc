// Issue 17 (hardening), on real daemons and real LMDB files: a damaged store gives
// Corruption errors, never a signal; the daemon out of file descriptors does not spin;
// idle connections cannot lock the viewers out; clients that never read their replies
// cannot grow the daemon's memory without bound.
#include <gtest/gtest.h>
#include <sys/resource.h>

#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>

#include "client/daemon_block_source.h"
#include "integration/daemon_harness.h"
#include "storage/layout.h"
#include "storage/store.h"

namespace voltree {
namespace {

using namespace testing_daemon;
namespace wire = client::wire;
namespace fs = std::filesystem;

constexpr uint64_t kCtBlockBytes = 34 * 34 * 34 * 2;

// Exit status of a shell command, 128 + signal when it was killed by one (the shell's
// convention), with its stdout and stderr.
int capture(const std::string& cmd, std::string* out) {
  out->clear();
  FILE* f = ::popen((cmd + " 2>&1").c_str(), "r");
  if (!f) return -1;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof(buf), f)) > 0) out->append(buf, n);
  int s = ::pclose(f);
  if (WIFSIGNALED(s)) return 128 + WTERMSIG(s);
  return WIFEXITED(s) ? WEXITSTATUS(s) : -1;
}

std::vector<uint8_t> msg_hello() {
  std::vector<uint8_t> b;
  wire::Writer w(&b);
  wire::encode(w, 1, wire::Hello{});
  return b;
}
std::vector<uint8_t> msg_open(const std::string& path) {
  std::vector<uint8_t> b;
  wire::Writer w(&b);
  wire::encode(w, 2, wire::Open{path});
  return b;
}

// utime + stime of a process, in seconds.
double cpu_seconds(pid_t pid) {
  std::ifstream f("/proc/" + std::to_string(pid) + "/stat");
  std::string s((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  const size_t close = s.rfind(')');
  if (close == std::string::npos) return -1;
  std::istringstream in(s.substr(close + 2));
  std::string field;
  double ut = 0, st = 0;
  for (int i = 3; i <= 15 && in >> field; ++i) {
    if (i == 14) ut = std::stod(field);
    if (i == 15) st = std::stod(field);
  }
  return (ut + st) / static_cast<double>(::sysconf(_SC_CLK_TCK));
}

// A field of /proc/PID/status in bytes (VmRSS, RssAnon: given in kB).
uint64_t status_bytes(pid_t pid, const std::string& key) {
  std::ifstream f("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(f, line)) {
    if (line.rfind(key + ":", 0) == 0) return std::stoull(line.substr(key.size() + 1)) * 1024;
  }
  return 0;
}

size_t count_lines(const std::string& text, const std::string& needle) {
  size_t n = 0;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) n += line.find(needle) != std::string::npos ? 1 : 0;
  return n;
}

// A non-blocking socket to the daemon (connect itself blocks).
int connect_raw(const std::string& path) {
  int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return -1;
  sockaddr_un a{};
  a.sun_family = AF_UNIX;
  std::strncpy(a.sun_path, path.c_str(), sizeof(a.sun_path) - 1);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) != 0) {
    ::close(fd);
    return -1;
  }
  ::fcntl(fd, F_SETFL, ::fcntl(fd, F_GETFL) | O_NONBLOCK);
  return fd;
}

// ---- 1. a damaged store ---------------------------------------------------------------

// LMDB page header: pgno u64, pad u16, flags u16, lower u16, upper u16; then the node
// offsets. A branch node: lo u16, hi u16, flags u16 (the child's page number, 48 bits),
// ksize u16, key.
constexpr size_t kPage = 4096;
constexpr uint16_t kBranch = 0x01, kLeaf = 0x02;

std::string slurp(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}
void spit(const std::string& p, const std::string& bytes) {
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}
uint16_t u16_at(const std::string& b, size_t at) {
  uint16_t v;
  std::memcpy(&v, b.data() + at, 2);
  return v;
}

class DamagedStore : public ::testing::Test {
 protected:
  void SetUp() override { load(ct_store(32)); }
  void load(const std::string& store) {
    store_ = store;
    branches_.clear();
    leaves_.clear();
    ASSERT_FALSE(store_.empty());
    original_ = slurp(store_ + "/data.mdb");
    ASSERT_GT(original_.size(), 8 * kPage);
    for (size_t p = 2; p < original_.size() / kPage; ++p) {
      const uint16_t flags = u16_at(original_, p * kPage + 10);
      if (flags == kBranch) branches_.push_back(p);
      if (flags == kLeaf) leaves_.push_back(p);
    }
  }
  // A copy of the store with data.mdb replaced.
  std::string copy_with(const std::string& name, const std::string& data) {
    const std::string copy = dir_ / name;
    fs::create_directories(copy);
    spit(copy + "/data.mdb", data);
    return copy;
  }
  // voltree info, verify and export, and voltreed with a viewer asking for every block:
  // none may die of a signal. True when verify (which reads everything) reported
  // corruption; a page LMDB no longer uses (freed by the import's last commit) may be
  // damaged without effect, so the callers require it of some pages, not all.
  bool expect_no_signal(const std::string& copy, const std::string& what) {
    SCOPED_TRACE(what);
    std::string out;
    int rc = capture(voltree_bin() + " info " + copy, &out);
    EXPECT_LT(rc, 128) << "info: " << out;
    rc = capture(voltree_bin() + " verify -q " + copy, &out);
    EXPECT_LT(rc, 128) << "verify: " << out;
    // "corruption: ..." per value, or "... is damaged: N problems" (a B-tree damaged so
    // that LMDB answers MDB_NOTFOUND for keys the node records name).
    const bool reported = rc != 0 && (out.find("orrupt") != std::string::npos ||
                                      out.find("is damaged") != std::string::npos);
    if (rc != 0) {
      EXPECT_TRUE(reported) << "verify fails with another error: " << out;
    }
    std::printf("%s: verify exit %d: %s\n", what.c_str(), rc, out.substr(0, 200).c_str());
    rc = capture(voltree_bin() + " export " + copy + " -o " + (dir_ / "x.raw"), &out);
    EXPECT_LT(rc, 128) << "export: " << out;

    DaemonProcess d(dir_, {"--mem", mem_for_slots(400, kCtBlockBytes), "--disk", "0",
                           "--workers", "2", copy},
                    "d-" + fs::path(copy).filename().string());
    // It may refuse the store at start-up (exit 1 with the reason) or serve it.
    auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
    std::shared_ptr<client::Client> c;
    while (d.running() && std::chrono::steady_clock::now() < deadline && !c) {
      auto cc = client::Client::Connect(d.socket(), std::chrono::milliseconds(500));
      if (cc.ok()) c = *cc;
      else std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    if (!c) {
      EXPECT_FALSE(d.running()) << "voltreed neither served nor exited";
      EXPECT_EQ(d.stop(), 1) << d.log();
      EXPECT_NE(d.log().find("orrupt"), std::string::npos) << d.log();
      return reported;
    }
    auto src = client::DaemonBlockSource::Open(c, copy);
    if (src.ok()) {
      Layout L((*src)->dataset().dims, (*src)->dataset().block);
      for (int level = 0; level < L.levels(); ++level) {
        auto l = (*src)->acquire(L.level_nodes(level));
        if (l.ok()) (void)(*l)->wait_all(std::chrono::seconds(30));
      }
    }
    EXPECT_TRUE(d.running()) << d.log();
    EXPECT_EQ(d.stop(), 0) << d.log();
    return reported;
  }
  TempDir dir_;
  std::string store_, original_;
  std::vector<size_t> branches_, leaves_;
};

TEST_F(DamagedStore, ATruncatedFileIsCorruptionNotASignal) {
  for (size_t keep : {original_.size() / 2, original_.size() - kPage}) {
    const std::string copy = copy_with("trunc" + std::to_string(keep), original_.substr(0, keep));
    std::string out;
    int rc = capture(voltree_bin() + " info " + copy, &out);
    EXPECT_EQ(rc, 1) << out;
    EXPECT_NE(out.find("truncated"), std::string::npos) << out;
    EXPECT_TRUE(expect_no_signal(copy, "truncated to " + std::to_string(keep)));
  }
}

TEST_F(DamagedStore, BranchPointersPastTheEndAreCorruptionNotASignal) {
  // Format 5 packs up to 64 blocks in one LMDB value: at 32^3 blocks the CT has a handful
  // of keys on one leaf page, at 8^3 some 300 packs, on leaf pages under a branch page.
  load(ct_store(8));
  ASSERT_FALSE(branches_.empty()) << "the CT store has no branch page";
  const uint64_t pages = original_.size() / kPage;
  size_t reported = 0;
  for (size_t p : branches_) {
    std::string data = original_;
    char* page = data.data() + p * kPage;
    const uint16_t lower = u16_at(data, p * kPage + 12);
    // Every child pointer past the end of the file but inside LMDB's map: SIGBUS before.
    for (size_t i = 0; 16 + 2 * i < lower; ++i) {
      const uint16_t off = u16_at(data, p * kPage + 16 + 2 * i);
      const uint64_t target = pages + 100 + i;
      const uint16_t lo = target & 0xffff, hi = (target >> 16) & 0xffff, fl = (target >> 32) & 0xffff;
      std::memcpy(page + off, &lo, 2);
      std::memcpy(page + off + 2, &hi, 2);
      std::memcpy(page + off + 4, &fl, 2);
    }
    reported += expect_no_signal(copy_with("branch" + std::to_string(p), data),
                                 "branch page " + std::to_string(p) + " pointing past the end");
  }
  EXPECT_GT(reported, 0u) << "no damaged branch page was noticed";
}

// A leaf node of a large value (F_BIGDATA: the value is on overflow pages) whose size says
// 256 MiB: LMDB hands back a value that runs past the end of the file (it checks the page
// number, not the size), and reading it was a SIGBUS.
TEST_F(DamagedStore, AValueRunningPastTheEndIsCorruptionNotASignal) {
  constexpr uint16_t kBigData = 0x01;
  size_t reported = 0, damaged_pages = 0;
  for (auto it = leaves_.rbegin(); it != leaves_.rend() && damaged_pages < 3; ++it) {
    const size_t p = *it;
    std::string data = original_;
    const uint16_t lower = u16_at(data, p * kPage + 12);
    size_t changed = 0;
    for (size_t i = 0; 16 + 2 * i < lower && 16 + 2 * i < kPage; ++i) {
      const uint16_t off = u16_at(data, p * kPage + 16 + 2 * i);
      if (size_t{off} + 8 > kPage || !(u16_at(data, p * kPage + off + 4) & kBigData)) continue;
      const uint32_t size = 256u << 20;
      std::memcpy(data.data() + p * kPage + off, &size, 4);
      ++changed;
    }
    if (changed == 0) continue;
    ++damaged_pages;
    reported += expect_no_signal(copy_with("bigdata" + std::to_string(p), data),
                                 "leaf page " + std::to_string(p) + ": " + std::to_string(changed) +
                                     " values of 256 MiB");
  }
  ASSERT_GT(damaged_pages, 0u) << "no leaf page with overflow values";
  EXPECT_GT(reported, 0u) << "no damaged value was noticed";
}

TEST_F(DamagedStore, ARandomPageIsCorruptionNotASignal) {
  std::mt19937_64 rng(17);
  std::vector<size_t> pick;
  if (!branches_.empty()) pick.push_back(branches_.front());
  for (size_t i = 0; i < leaves_.size() && pick.size() < 4; i += std::max<size_t>(leaves_.size() / 3, 1))
    pick.push_back(leaves_[i]);
  size_t reported = 0;
  for (size_t p : pick) {
    std::string data = original_;
    for (size_t i = 0; i < kPage; i += 8) {
      const uint64_t r = rng();
      std::memcpy(data.data() + p * kPage + i, &r, 8);
    }
    reported += expect_no_signal(copy_with("random" + std::to_string(p), data),
                                 "page " + std::to_string(p) + " overwritten with random bytes");
  }
  EXPECT_GT(reported, 0u) << "no damaged page was noticed";
}

// A block the daemon cannot rebuild (a coefficient value damaged in place: its checksum
// fails) is reported by the lease's poll, as the local source reports it: a viewer polls
// and never calls wait_all, and waited for it forever, its image the root's stand-in.
TEST_F(DamagedStore, ABlockThatCannotBeRebuiltFailsThePollThatLearnsIt) {
  // Damage bytes in the middle of the file until verify names a node whose value fails.
  std::string copy, node;
  std::string out;
  for (size_t at = original_.size() / 2; node.empty() && at < original_.size() - 64; at += 7 * kPage + 123) {
    std::string data = original_;
    for (size_t i = 0; i < 64; ++i) data[at + i] = static_cast<char>(~data[at + i]);
    copy = copy_with("flip" + std::to_string(at), data);
    (void)capture(voltree_bin() + " verify " + copy, &out);
    const size_t c = out.find("coef L");
    if (c != std::string::npos && out.find("checksum mismatch", c) != std::string::npos)
      node = out.substr(c + 5, out.find(':', c) - c - 5);
  }
  ASSERT_FALSE(node.empty()) << "no damaged coefficient value found: " << out;
  DaemonProcess d(dir_, {"--mem", mem_for_slots(400, kCtBlockBytes), "--disk", "0", copy}, "d-poll");
  ASSERT_TRUE(d.wait_ready()) << d.log();
  auto c = client::Client::Connect(d.socket());
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  auto src = client::DaemonBlockSource::Open(*c, copy);
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  const Layout L((*src)->dataset().dims, (*src)->dataset().block);
  // Every level: the damaged node is in one of them.
  Status failed;
  for (int level = 0; level < L.levels() && failed.ok(); ++level) {
    auto lease = (*src)->acquire(L.level_nodes(level));
    ASSERT_TRUE(lease.ok()) << lease.status().ToString();
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    while ((*lease)->pending() > 0 && std::chrono::steady_clock::now() < deadline) {
      auto r = (*lease)->poll();
      if (!r.ok()) {
        failed = r.status();
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
    }
  }
  EXPECT_EQ(failed.code(), Status::Code::kCorruption) << failed.ToString();
  EXPECT_NE(failed.message().find(node), std::string::npos) << failed.ToString() << " (verify named " << node << ")";
  EXPECT_TRUE(d.running()) << d.log();
}

// ---- 2-4. the daemon's connection limits ------------------------------------------------

class Limits : public ::testing::Test {
 protected:
  void SetUp() override {
    store_ = ct_store(32);
    ASSERT_FALSE(store_.empty());
  }
  void start(std::vector<std::string> extra = {}) {
    std::vector<std::string> args = {"--mem", mem_for_slots(400, kCtBlockBytes), "--disk", "0",
                                     "--workers", "1"};
    args.insert(args.end(), extra.begin(), extra.end());
    args.push_back(store_);
    d_ = std::make_unique<DaemonProcess>(dir_, args);
    ASSERT_TRUE(d_->wait_ready());
  }
  void TearDown() override {
    for (int fd : fds_) ::close(fd);
  }
  TempDir dir_;
  std::string store_;
  std::unique_ptr<DaemonProcess> d_;
  std::vector<int> fds_;
};

TEST_F(Limits, OutOfFileDescriptorsTheDaemonDoesNotSpin) {
  // voltreed under RLIMIT_NOFILE 64 (the child inherits the limit at fork).
  rlimit old{};
  ASSERT_EQ(::getrlimit(RLIMIT_NOFILE, &old), 0);
  rlimit low = old;
  low.rlim_cur = 64;
  ASSERT_EQ(::setrlimit(RLIMIT_NOFILE, &low), 0);
  d_ = std::make_unique<DaemonProcess>(
      dir_, std::vector<std::string>{"--mem", mem_for_slots(400, kCtBlockBytes), "--disk", "0",
                                     "--workers", "1", "--handshake-timeout-ms", "600000",
                                     store_});
  ASSERT_EQ(::setrlimit(RLIMIT_NOFILE, &old), 0);
  ASSERT_TRUE(d_->wait_ready());

  // More connections than it has descriptors for; they stay open (no hello, no timeout).
  for (int i = 0; i < 120; ++i) {
    int fd = connect_raw(d_->socket());
    if (fd >= 0) fds_.push_back(fd);
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  const size_t lines_before = count_lines(d_->log(), "accept:");
  const double cpu0 = cpu_seconds(d_->pid());
  // New connections keep coming while it is out of descriptors.
  for (int i = 0; i < 20; ++i) {
    int fd = connect_raw(d_->socket());
    if (fd >= 0) fds_.push_back(fd);
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  const double cpu = cpu_seconds(d_->pid()) - cpu0;
  const size_t lines = count_lines(d_->log(), "accept:");
  std::printf("out of fds: %.3f CPU-s in 2 s; %zu accept log lines (%zu before the 2 s)\n", cpu,
              lines, lines_before);
  EXPECT_LT(cpu, 0.3) << "the daemon spins on its listening socket";
  EXPECT_LE(lines, 5u) << d_->log().substr(0, 4000);
  EXPECT_GT(lines, 0u) << "the condition is logged";
  ASSERT_TRUE(d_->running());

  // Once connections close it serves again.
  for (int fd : fds_) ::close(fd);
  fds_.clear();
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  auto c = client::Client::Connect(d_->socket(), std::chrono::milliseconds(3000));
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  EXPECT_NE(stat(**c, "clients"), UINT64_MAX);
}

TEST_F(Limits, IdleConnectionsDoNotLockViewersOut) {
  start({"--handshake-timeout-ms", "1500"});
  // A client held open throughout, once the daemon has reaped wait_ready()'s connection:
  // otherwise that connection, still counted while its close is pending, frees a slot
  // under the per-uid limit just after the idle ones fill it, and a viewer gets in
  // without any handshake timeout (CI failed so).
  auto witness = client::Client::Connect(d_->socket(), std::chrono::milliseconds(3000));
  ASSERT_TRUE(witness.ok()) << witness.status().ToString();
  ASSERT_EQ(wait_stat(**witness, "clients", [](uint64_t v) { return v == 1; }), 1u);
  // 300 connections that never say hello: more than the 256 slots.
  for (int i = 0; i < 300; ++i) {
    int fd = connect_raw(d_->socket());
    ASSERT_GE(fd, 0) << i;
    fds_.push_back(fd);
  }
  // Over the per-uid limit: refused with an error frame, then closed.
  {
    RawConnection over(d_->socket());
    ASSERT_TRUE(over.connected());
    wire::FrameHeader h;
    std::vector<uint8_t> payload;
    ASSERT_TRUE(over.read_frame(&h, &payload, std::chrono::seconds(5)));
    EXPECT_EQ(h.type, static_cast<uint16_t>(wire::MessageType::kError));
    wire::Reader r(payload.data(), payload.size());
    uint32_t code;
    std::string message;
    ASSERT_TRUE(wire::decode_error(r, &code, &message));
    EXPECT_NE(message.find("too many connections"), std::string::npos) << message;
  }
  // After the handshake timeout the idle ones are gone and a viewer is served.
  const auto t0 = std::chrono::steady_clock::now();
  std::shared_ptr<client::Client> viewer;
  while (!viewer && std::chrono::steady_clock::now() - t0 < std::chrono::seconds(10)) {
    auto c = client::Client::Connect(d_->socket(), std::chrono::milliseconds(1000));
    if (c.ok()) viewer = *c;
    else std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ASSERT_TRUE(viewer) << "locked out";
  const auto waited = std::chrono::steady_clock::now() - t0;
  std::printf("the viewer was served after %.0f ms\n",
              std::chrono::duration<double, std::milli>(waited).count());
  auto src = client::DaemonBlockSource::Open(viewer, store_);
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  auto l = (*src)->acquire({NodeId::Make(0, 0, 0, 0)});
  ASSERT_TRUE(l.ok());
  EXPECT_TRUE((*l)->wait_all(std::chrono::seconds(10)).ok());
  EXPECT_EQ(wait_stat(*viewer, "clients", [](uint64_t v) { return v == 2; }), 2u);
  const std::string log = d_->log();
  EXPECT_NE(log.find("sent no hello within 1500 ms"), std::string::npos) << log.substr(0, 4000);
  EXPECT_NE(log.find("(at most 192)"), std::string::npos) << log.substr(0, 4000);
}

TEST_F(Limits, ClientsThatNeverReadDoNotGrowTheDaemon) {
  start();
  const uint64_t rss0 = status_bytes(d_->pid(), "RssAnon");
  // 60 clients flood stats requests (22x larger replies) and never read.
  std::vector<uint8_t> flood = msg_hello();
  std::vector<uint8_t> open = msg_open(store_);
  flood.insert(flood.end(), open.begin(), open.end());
  {
    wire::Writer w(&flood);
    for (int i = 0; i < 512 * 1024 / 12; ++i) wire::encode_stats_request(w, 3);
  }
  std::vector<size_t> sent;
  for (int i = 0; i < 60; ++i) {
    int fd = connect_raw(d_->socket());
    ASSERT_GE(fd, 0);
    fds_.push_back(fd);
    sent.push_back(0);
  }
  const auto t0 = std::chrono::steady_clock::now();
  while (std::chrono::steady_clock::now() - t0 < std::chrono::seconds(5)) {
    bool any = false;
    for (size_t i = 0; i < fds_.size(); ++i) {
      if (sent[i] == flood.size()) continue;
      ssize_t s = ::send(fds_[i], flood.data() + sent[i], flood.size() - sent[i], MSG_NOSIGNAL | MSG_DONTWAIT);
      if (s > 0) sent[i] += static_cast<size_t>(s), any = true;
    }
    if (!any) std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  const uint64_t rss = status_bytes(d_->pid(), "RssAnon");
  const uint64_t vmrss = status_bytes(d_->pid(), "VmRSS");
  std::printf("60 clients not reading: RssAnon %.1f MiB (%.1f MiB before), VmRSS %.1f MiB\n",
              rss / 1048576.0, rss0 / 1048576.0, vmrss / 1048576.0);
  EXPECT_LT(rss, rss0 + (160ull << 20)) << "output queued without a bound";
  ASSERT_TRUE(d_->running());
  // It still serves a viewer that reads.
  auto c = client::Client::Connect(d_->socket(), std::chrono::milliseconds(3000));
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  EXPECT_NE(stat(**c, "clients"), UINT64_MAX);
  // The flooders go; their memory goes with them.
  for (int fd : fds_) ::close(fd);
  fds_.clear();
  EXPECT_EQ(wait_stat(**c, "clients", [](uint64_t v) { return v == 1; }), 1u);
}

// A connection closed for a protocol error while ~1 MiB of its replies are unread (more
// than the socket holds): the error frame comes after them, not lost at the close.
TEST_F(Limits, TheErrorFrameBehindUnreadRepliesIsDelivered) {
  start();
  std::vector<uint8_t> bytes = msg_hello();
  {
    wire::Writer w(&bytes);
    for (int i = 0; i < 4000; ++i) wire::encode_stats_request(w, 3);
  }
  std::vector<uint8_t> bad(wire::kFrameHeaderBytes);
  const uint32_t len = 0;
  const uint16_t type = 99;  // unknown message type: a protocol error
  std::memcpy(bad.data(), &len, 4);
  std::memcpy(bad.data() + 4, &type, 2);
  bytes.insert(bytes.end(), bad.begin(), bad.end());
  RawConnection raw(d_->socket());
  ASSERT_TRUE(raw.connected());
  ASSERT_TRUE(raw.send(bytes));
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // all processed, replies backed up
  wire::FrameHeader h{};
  std::vector<uint8_t> payload;
  size_t frames = 0;
  uint16_t last = 0;
  while (raw.read_frame(&h, &payload, std::chrono::seconds(3))) {
    ++frames;
    last = h.type;
  }
  EXPECT_EQ(frames, 4000u + 1 + 1) << "hello reply, 4000 stats replies, the error";
  EXPECT_EQ(last, static_cast<uint16_t>(wire::MessageType::kError));
  EXPECT_TRUE(d_->running());
}

}  // namespace
}  // namespace voltree
