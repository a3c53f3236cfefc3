// Faults a daemon must survive: a viewer killed with -9 while holding pins (its pins go),
// malformed, oversized and out-of-range messages (only that connection closes), and a
// connection from another user (refused).
#include <grp.h>
#include <gtest/gtest.h>

#include <set>
#include <pwd.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <csignal>
#include <cstring>
#include <limits>

#include "client/daemon_block_source.h"
#include "integration/daemon_harness.h"
#include "storage/store.h"

namespace voltree {
namespace {

using namespace testing_daemon;
namespace wire = client::wire;

constexpr uint64_t kCtBlockBytes = 34 * 34 * 34 * 2;

class Faults : public ::testing::Test {
 protected:
  void SetUp() override {
    store_ = ct_store(32);
    ASSERT_FALSE(store_.empty());
  }
  void start(std::vector<std::string> extra = {}, uint32_t slots = 400) {
    std::vector<std::string> args = {"--mem", mem_for_slots(slots, kCtBlockBytes), "--disk", "0"};
    args.insert(args.end(), extra.begin(), extra.end());
    args.push_back(store_);
    d_ = std::make_unique<DaemonProcess>(dir_, args);
    ASSERT_TRUE(d_->wait_ready());
    auto c = client::Client::Connect(d_->socket());
    ASSERT_TRUE(c.ok());
    admin_ = *c;
  }
  TempDir dir_;
  std::string store_;
  std::unique_ptr<DaemonProcess> d_;
  std::shared_ptr<client::Client> admin_;
};

TEST_F(Faults, AViewerKilledWithNineFreesItsPins) {
  start();
  ChildProcess viewer([&](int fd) {
    auto c = client::Client::Connect(d_->socket());
    if (!c.ok()) return 1;
    auto src = client::DaemonBlockSource::Open(*c, store_);
    if (!src.ok()) return 2;
    Layout L((*src)->dataset().dims, (*src)->dataset().block);
    auto l3 = L.level_nodes(3);
    auto held = (*src)->acquire({l3.begin(), l3.begin() + 50});
    if (!held.ok() || !(*held)->wait_all(std::chrono::seconds(30)).ok()) return 3;
    // A second lease still waiting for its blocks when the viewer dies.
    auto waiting = (*src)->acquire({l3.begin() + 50, l3.begin() + 250});  // cut <= slots/2
    if (!waiting.ok()) return 4;
    write_all(fd, "R", 1);
    for (;;) ::pause();
  });
  ASSERT_EQ(viewer.read_n(1, std::chrono::seconds(30)), "R");
  EXPECT_GE(stat(*admin_, "pinned_blocks"), 50u);
  EXPECT_EQ(stat(*admin_, "leases"), 2u);
  viewer.kill9();
  EXPECT_EQ(wait_stat(*admin_, "leases", [](uint64_t v) { return v == 0; }), 0u);
  EXPECT_EQ(wait_stat(*admin_, "queued_jobs", [](uint64_t v) { return v == 0; }), 0u);
  EXPECT_EQ(wait_stat(*admin_, "running_jobs", [](uint64_t v) { return v == 0; }), 0u);
  EXPECT_EQ(stat(*admin_, "pinned_blocks"), 0u) << "the dead viewer's pins are released";
  EXPECT_EQ(stat(*admin_, "clients"), 1u);
  EXPECT_GT(stat(*admin_, "cancelled_jobs"), 0u) << "rebuilds nobody waits for are dropped";
}

// A daemon that does not answer in time (stopped here with SIGSTOP): the request fails, the
// client drops the connection rather than read a late reply as the next one's, and once
// the daemon runs again it sees the connection closed and frees the lease it held.
TEST_F(Faults, ARequestWithoutAReplyInTimeDropsTheConnectionAndItsLeases) {
  start();
  auto c = client::Client::Connect(d_->socket());
  ASSERT_TRUE(c.ok());
  auto src = client::DaemonBlockSource::Open(*c, store_);
  ASSERT_TRUE(src.ok()) << src.status().ToString();
  Layout L((*src)->dataset().dims, (*src)->dataset().block);
  auto l2 = L.level_nodes(2);
  auto held = (*src)->acquire({l2.begin(), l2.begin() + 8});
  ASSERT_TRUE(held.ok());
  ASSERT_TRUE((*held)->wait_all(std::chrono::seconds(30)).ok());
  ASSERT_EQ(stat(*admin_, "leases"), 1u);
  (*c)->set_reply_timeout(std::chrono::milliseconds(300));
  ASSERT_EQ(::kill(d_->pid(), SIGSTOP), 0);
  auto s = (*c)->stats();
  ASSERT_EQ(::kill(d_->pid(), SIGCONT), 0);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.status().ToString().find("connection dropped"), std::string::npos) << s.status().ToString();
  EXPECT_FALSE((*c)->connected());
  EXPECT_FALSE((*c)->stats().ok()) << "no request on a dropped connection";
  EXPECT_EQ(wait_stat(*admin_, "leases", [](uint64_t v) { return v == 0; }), 0u)
      << "the daemon released the dropped connection's lease";
  EXPECT_EQ(wait_stat(*admin_, "pinned_blocks", [](uint64_t v) { return v == 0; }), 0u);
  EXPECT_EQ(stat(*admin_, "clients"), 1u);
}

// A block the store cannot give back (a flipped bit in its coefficients) is reported to
// the viewer as failed — with its descendants, which are rebuilt from it — and never
// handed out; its neighbours are served with the apron towards it clamped (logged), and
// the rest as usual.
TEST_F(Faults, AStoreErrorIsReportedNotServed) {
  const std::string copy = dir_ / "bad.voltree";
  std::filesystem::copy(store_, copy, std::filesystem::copy_options::recursive);
  const NodeId victim = NodeId::Make(2, 1, 1, 0);
  {
    std::string coef;
    {
      auto s = Store::Open(copy);
      ASSERT_TRUE(s.ok());
      auto c = (*s)->coefficients(victim);
      ASSERT_TRUE(c.ok());
      coef = *c;
      ASSERT_GT(coef.size(), 64u);
    }
    std::ifstream in(copy + "/data.mdb", std::ios::binary);
    std::string file((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    auto at = file.find(coef);
    ASSERT_NE(at, std::string::npos);
    file[at + coef.size() / 2] ^= 0x10;
    std::ofstream out(copy + "/data.mdb", std::ios::binary | std::ios::trunc);
    out.write(file.data(), static_cast<std::streamsize>(file.size()));
  }
  store_ = copy;
  start();
  auto src = client::DaemonBlockSource::Open(admin_, copy);
  ASSERT_TRUE(src.ok());
  Layout L((*src)->dataset().dims, (*src)->dataset().block);
  NodeId kids[8];
  ASSERT_GT(L.children(victim, kids), 0);
  // A neighbour's apron holds the victim's voxels: it is served with that side clamped; a
  // block two tiles away is whole.
  const NodeId neighbour = NodeId::Make(2, 0, 0, 0), fine = NodeId::Make(2, 3, 3, 0);
  ASSERT_TRUE(L.exists(fine));
  auto lease = (*src)->acquire({victim, fine, kids[0], neighbour});
  ASSERT_TRUE(lease.ok());
  Status s = (*lease)->wait_all(std::chrono::seconds(30));
  EXPECT_TRUE(s.IsCorruption()) << s.ToString();
  // In words, with where to look (it said "status 3").
  EXPECT_NE(s.message().find("the daemon met damaged data there"), std::string::npos) << s.ToString();
  EXPECT_NE(s.message().find("voltree verify"), std::string::npos) << s.ToString();
  EXPECT_EQ((*lease)->pending(), 0u);
  std::set<uint64_t> served;
  for (const BlockView& v : (*lease)->ready()) served.insert(v.id.raw());
  EXPECT_EQ(served, (std::set<uint64_t>{fine.raw(), neighbour.raw()})) << "the victim and its child are not handed out";
  EXPECT_EQ(stat(*admin_, "failed_blocks"), 2u) << "the bad block and its child";
  EXPECT_TRUE(d_->running());
  EXPECT_NE(d_->log().find("checksum"), std::string::npos) << d_->log();
  EXPECT_NE(d_->log().find(neighbour.ToString() + " served with its apron towards " + victim.ToString() + " clamped"),
            std::string::npos)
      << d_->log();
}

// Frames the client library would never send.
std::vector<uint8_t> frame(uint16_t type, const std::vector<uint8_t>& payload,
                           uint32_t length_override = 0xffffffffu, uint16_t zero = 0) {
  std::vector<uint8_t> b(wire::kFrameHeaderBytes);
  uint32_t len = length_override != 0xffffffffu ? length_override
                                                : static_cast<uint32_t>(payload.size());
  uint32_t req = 1;
  std::memcpy(b.data(), &len, 4);
  std::memcpy(b.data() + 4, &type, 2);
  std::memcpy(b.data() + 6, &zero, 2);
  std::memcpy(b.data() + 8, &req, 4);
  if (!payload.empty()) {  // (not insert(): GCC 12 -O3 warns on an empty range)
    b.resize(wire::kFrameHeaderBytes + payload.size());
    std::memcpy(b.data() + wire::kFrameHeaderBytes, payload.data(), payload.size());
  }
  return b;
}
template <typename T>
void put(std::vector<uint8_t>& b, T v) {
  const auto* p = reinterpret_cast<const uint8_t*>(&v);
  b.insert(b.end(), p, p + sizeof(T));
}
std::vector<uint8_t> hello(uint32_t version = wire::kProtocolVersion) {
  std::vector<uint8_t> p;
  put(p, version);
  return frame(1, p);
}
std::vector<uint8_t> open_msg(const std::string& path) {
  std::vector<uint8_t> p;
  put(p, static_cast<uint32_t>(path.size()));
  p.insert(p.end(), path.begin(), path.end());
  return frame(3, p);
}
std::vector<uint8_t> acquire_msg(uint32_t dataset, const std::vector<uint64_t>& nodes,
                                 uint32_t count_override = 0xffffffffu,
                                 float priority = 1.0f) {
  std::vector<uint8_t> p;
  put(p, dataset);
  put(p, count_override != 0xffffffffu ? count_override : static_cast<uint32_t>(nodes.size()));
  for (uint64_t n : nodes) {
    put(p, n);
    put(p, priority);
  }
  return frame(5, p);
}

TEST_F(Faults, BadMessagesCloseOnlyTheirConnection) {
  start();
  // A viewer with a lease open, to show nothing else is touched.
  auto good = client::DaemonBlockSource::Open(admin_, store_);
  ASSERT_TRUE(good.ok());
  Layout L((*good)->dataset().dims, (*good)->dataset().block);
  auto l2 = L.level_nodes(2);
  auto held = (*good)->acquire(l2);
  ASSERT_TRUE(held.ok());
  ASSERT_TRUE((*held)->wait_all(std::chrono::seconds(30)).ok());
  const uint64_t pinned = stat(*admin_, "pinned_blocks");
  ASSERT_EQ(pinned, l2.size());

  const uint64_t root = L.root().raw();
  const uint64_t outside = NodeId::Make(2, 99, 0, 0).raw();  // level 2 is 4x4x2 blocks
  const uint64_t bad_level = NodeId::Make(7, 0, 0, 0).raw();
  std::vector<uint8_t> nan_vis;
  put(nan_vis, uint32_t{0});
  put(nan_vis, uint32_t{1});
  put(nan_vis, root);
  put(nan_vis, std::numeric_limits<float>::quiet_NaN());
  std::vector<uint8_t> release_unknown;
  put(release_unknown, uint32_t{12345});
  std::vector<uint8_t> random_bytes(64);
  for (size_t i = 0; i < random_bytes.size(); ++i) random_bytes[i] = static_cast<uint8_t>(i * 37 + 11);

  struct Case {
    const char* what;
    bool needs_hello;
    std::vector<uint8_t> bytes;
  };
  const std::vector<Case> cases = {
      {"garbage bytes", false, random_bytes},
      {"unknown message type", true, frame(99, {})},
      {"nonzero header padding", true, frame(10, {}, 0xffffffffu, 1)},
      {"oversized frame", true, frame(5, {}, wire::kMaxPayloadBytes + 1)},
      {"acquire before hello", false, acquire_msg(0, {root})},
      {"second hello", true, hello()},
      {"acquire count over the bound", true, acquire_msg(0, {root}, wire::kMaxCutBlocks + 1)},
      {"acquire count disagrees with the entries", true, acquire_msg(0, {root, root}, 3)},
      {"acquire of a node outside the volume", true, acquire_msg(0, {root, outside})},
      {"acquire of a level the store lacks", true, acquire_msg(0, {bad_level})},
      {"acquire with a NaN priority", true,
       acquire_msg(0, {root}, 0xffffffffu, std::numeric_limits<float>::quiet_NaN())},
      {"acquire for a dataset never opened", true, acquire_msg(7, {root})},
      {"release of an unknown lease", true, frame(8, release_unknown)},
      {"visibility that is NaN", true, frame(9, nan_vis)},
      {"stats with a payload", true, frame(10, {1, 2, 3})},
      {"a reply type sent to the daemon", true, frame(2, {})},
  };
  uint64_t errors = stat(*admin_, "protocol_errors");
  for (const Case& c : cases) {
    RawConnection raw(d_->socket());
    ASSERT_TRUE(raw.connected());
    if (c.needs_hello) {
      ASSERT_TRUE(raw.send(hello()));
      ASSERT_TRUE(raw.send(open_msg(store_)));
    }
    ASSERT_TRUE(raw.send(c.bytes));
    std::vector<uint8_t> got;
    EXPECT_TRUE(raw.read_until_closed(&got, std::chrono::seconds(5)))
        << c.what << ": the daemon must close the connection";
    EXPECT_EQ(stat(*admin_, "protocol_errors"), ++errors) << c.what;
    EXPECT_EQ(stat(*admin_, "pinned_blocks"), pinned) << c.what << ": other leases untouched";
  }
  // The good viewer goes on as if nothing happened.
  auto again = (*good)->acquire(L.level_nodes(1));
  ASSERT_TRUE(again.ok()) << again.status().ToString();
  EXPECT_TRUE((*again)->wait_all(std::chrono::seconds(10)).ok());
  EXPECT_TRUE(d_->running());
}

TEST_F(Faults, RefusableRequestsGetAnErrorAndKeepTheConnection) {
  start({}, 200);  // leases may hold at most 200 - 25 - 2 x (workers + 2) < 210 blocks
  RawConnection raw(d_->socket());
  ASSERT_TRUE(raw.send(hello()));
  wire::FrameHeader h;
  std::vector<uint8_t> p;
  ASSERT_TRUE(raw.read_frame(&h, &p, std::chrono::seconds(5)));
  EXPECT_EQ(h.type, 2);
  // A store the daemon does not serve: NotFound.
  ASSERT_TRUE(raw.send(open_msg("/no/such.voltree")));
  ASSERT_TRUE(raw.read_frame(&h, &p, std::chrono::seconds(5)));
  EXPECT_EQ(h.type, static_cast<uint16_t>(wire::MessageType::kError));
  // A cut larger than the cache's lease capacity: ResourceExhausted.
  ASSERT_TRUE(raw.send(open_msg(store_)));
  ASSERT_TRUE(raw.read_frame(&h, &p, std::chrono::seconds(5)));
  ASSERT_EQ(h.type, static_cast<uint16_t>(wire::MessageType::kOpenReply));
  Layout L({256, 256, 108}, {32, 32, 32});
  std::vector<uint64_t> many;
  for (int i = 0; i < 210; ++i) many.push_back(L.level_nodes(3)[i].raw());
  ASSERT_TRUE(raw.send(acquire_msg(0, many)));
  ASSERT_TRUE(raw.read_frame(&h, &p, std::chrono::seconds(5)));
  ASSERT_EQ(h.type, static_cast<uint16_t>(wire::MessageType::kError));
  uint32_t code;
  std::memcpy(&code, p.data(), 4);
  EXPECT_EQ(code, static_cast<uint32_t>(Status::Code::kResourceExhausted));
  // Still open: stats works on the same connection.
  ASSERT_TRUE(raw.send(frame(10, {})));
  ASSERT_TRUE(raw.read_frame(&h, &p, std::chrono::seconds(5)));
  EXPECT_EQ(h.type, static_cast<uint16_t>(wire::MessageType::kStatsReply));
  EXPECT_EQ(stat(*admin_, "protocol_errors"), 0u);
  // A client of another protocol version is told so and closed.
  RawConnection old(d_->socket());
  ASSERT_TRUE(old.send(hello(999)));
  ASSERT_TRUE(old.read_frame(&h, &p, std::chrono::seconds(5)));
  EXPECT_EQ(h.type, static_cast<uint16_t>(wire::MessageType::kError));
  std::vector<uint8_t> rest;
  EXPECT_TRUE(old.read_until_closed(&rest, std::chrono::seconds(5)));
}

// Another uid must be refused by the SO_PEERCRED check. Needs root: the test creates a
// system user (and removes it again), makes the socket reachable for it, and connects as
// that user from a forked child. Without root it is skipped; the check is
// Server::peer_allowed in daemon/server.cc.
// Each test uses its own user, so that tests run in parallel do not remove each other's.
class OtherUser {
 public:
  explicit OtherUser(std::string name) : name_(std::move(name)) {
    if (::geteuid() != 0) return;
    if (::getpwnam(name_.c_str()) == nullptr) {
      created_ = run("useradd --system --no-create-home --shell /usr/sbin/nologin " + name_ +
                     " >/dev/null 2>&1") == 0;
    }
    passwd* pw = ::getpwnam(name_.c_str());
    if (pw) {
      uid_ = pw->pw_uid;
      gid_ = pw->pw_gid;
      ok_ = true;
    }
  }
  ~OtherUser() {
    if (created_) run("userdel " + name_ + " >/dev/null 2>&1");
  }
  bool ok() const { return ok_; }
  uid_t uid() const { return uid_; }
  gid_t gid() const { return gid_; }

 private:
  std::string name_;
  bool created_ = false, ok_ = false;
  uid_t uid_ = 0;
  gid_t gid_ = 0;
};

// In a child process: becomes `user` (its primary group only), connects to `socket` and
// acquires the root of `store`. 0 when served; 1 (the error written to fd) when the
// connection fails; 2-4 for the later steps; 20 when the child could not become the user.
// gid: the group to run with (default: the user's primary group).
int acquire_root_as(const OtherUser& user, const std::string& socket, const std::string& store,
                    int fd, gid_t gid = static_cast<gid_t>(-1)) {
  if (gid == static_cast<gid_t>(-1)) gid = user.gid();
  if (::setgroups(0, nullptr) != 0 || ::setgid(gid) != 0 || ::setuid(user.uid()) != 0) {
    return 20;
  }
  auto c = client::Client::Connect(socket, std::chrono::milliseconds(3000));
  if (!c.ok()) {
    std::string m = c.status().ToString();
    write_all(fd, m.data(), m.size());
    return 1;
  }
  auto src = client::DaemonBlockSource::Open(*c, store);
  if (!src.ok()) return 2;
  auto l = (*src)->acquire({NodeId::Make(0, 0, 0, 0)});
  if (!l.ok() || !(*l)->wait_all(std::chrono::seconds(10)).ok()) return 3;
  return (*l)->ready().size() == 1 ? 0 : 4;
}

TEST_F(Faults, AnotherUserIsRefused) {
  if (::geteuid() != 0) {
    GTEST_SKIP() << "needs root to create a second user (CI runs as root); the check is "
                    "SO_PEERCRED in daemon/server.cc";
  }
  OtherUser other("voltree-test-peer");
  if (!other.ok()) GTEST_SKIP() << "useradd is not available here";
  start();
  // Let the other user reach the socket file, so that only the credentials check stands.
  ASSERT_EQ(::chmod(dir_.path().c_str(), 0755), 0);
  ASSERT_EQ(::chmod(d_->socket().c_str(), 0666), 0);
  struct stat st;
  ASSERT_EQ(::stat(("/dev/shm" + wire::segment_name(::geteuid(), d_->pid())).c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0600u) << "segment: owner only";

  ChildProcess intruder([&](int fd) {
    if (::setgroups(0, nullptr) != 0 || ::setgid(other.gid()) != 0 || ::setuid(other.uid()) != 0) {
      return 20;
    }
    auto c = client::Client::Connect(d_->socket(), std::chrono::milliseconds(3000));
    std::string msg = c.ok() ? "connected" : c.status().ToString();
    write_all(fd, msg.data(), msg.size());
    return c.ok() ? 1 : 0;
  });
  std::string msg = intruder.read_all(std::chrono::seconds(10));
  EXPECT_EQ(intruder.wait(std::chrono::seconds(10)), 0) << msg;
  EXPECT_NE(msg.find("permission denied"), std::string::npos) << msg;
  EXPECT_EQ(stat(*admin_, "refused_connections"), 1u);
  EXPECT_NE(d_->log().find("refused a connection"), std::string::npos);
  EXPECT_EQ(stat(*admin_, "clients"), 1u);
}

TEST_F(Faults, TheGroupOptionLetsMembersIn) {
  if (::geteuid() != 0) {
    GTEST_SKIP() << "needs root to create a second user (CI runs as root)";
  }
  OtherUser other("voltree-test-grp");
  if (!other.ok()) GTEST_SKIP() << "useradd is not available here";
  group* g = ::getgrgid(other.gid());
  ASSERT_NE(g, nullptr);
  start({"--group", g->gr_name});
  ASSERT_EQ(::chmod(dir_.path().c_str(), 0755), 0);
  struct stat st;
  ASSERT_EQ(::stat(d_->socket().c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0660u);
  EXPECT_EQ(st.st_gid, other.gid());
  ASSERT_EQ(::stat(("/dev/shm" + wire::segment_name(::geteuid(), d_->pid())).c_str(), &st), 0);
  EXPECT_EQ(st.st_mode & 0777, 0640u) << "segment: group-readable";
  EXPECT_EQ(st.st_gid, other.gid());

  const std::string store = store_;
  ChildProcess member([&](int fd) { return acquire_root_as(other, d_->socket(), store, fd); });
  std::string msg = member.read_all(std::chrono::seconds(15));
  EXPECT_EQ(member.wait(std::chrono::seconds(15)), 0) << msg;
  EXPECT_EQ(stat(*admin_, "refused_connections"), 0u);
}

// --group: the socket's directory, when the daemon creates it, must let the group reach
// the socket (it was 0700: members got EACCES). Nothing is chmodded by the test.
TEST_F(Faults, TheGroupOptionMakesTheSocketDirectoryReachable) {
  if (::geteuid() != 0) {
    GTEST_SKIP() << "needs root to create a second user (CI runs as root)";
  }
  OtherUser other("voltree-test-gdir");
  if (!other.ok()) GTEST_SKIP() << "useradd is not available here";
  group* g = ::getgrgid(other.gid());
  ASSERT_NE(g, nullptr);
  // dir_ is 0755 (TempDir); the daemon creates run/ and run/sub/ itself.
  DaemonProcess d(dir_, {"--group", g->gr_name, "--mem", mem_for_slots(400, kCtBlockBytes),
                         "--disk", "0", store_},
                  "run/sub/d");
  ASSERT_TRUE(d.wait_ready());
  for (const std::string sub : {"run", "run/sub"}) {
    struct stat st;
    ASSERT_EQ(::stat((dir_ / sub).c_str(), &st), 0);
    EXPECT_EQ(st.st_mode & 0777, 0750u) << sub;
    EXPECT_EQ(st.st_gid, other.gid()) << sub;
  }
  const std::string store = store_;
  ChildProcess member([&](int fd) { return acquire_root_as(other, d.socket(), store, fd); });
  std::string msg = member.read_all(std::chrono::seconds(15));
  EXPECT_EQ(member.wait(std::chrono::seconds(15)), 0) << msg;
  EXPECT_EQ(d.stop(), 0);
}

// The case --group is for: a daemon run by one user (a lab's service account), its clients
// run by the members of its group. The socket directory is the owner's (0750), so a
// member's client must trust that owner's daemon behind a socket it names, and nobody
// else's (docs/SECURITY.md).
TEST_F(Faults, AGroupMemberUsesAnotherUsersSharedDaemon) {
  if (::geteuid() != 0) {
    GTEST_SKIP() << "needs root to create two users (CI runs as root)";
  }
  OtherUser owner("voltree-test-sown"), member("voltree-test-smem");
  if (!owner.ok() || !member.ok()) GTEST_SKIP() << "useradd is not available here";
  group* g = ::getgrgid(owner.gid());
  ASSERT_NE(g, nullptr);
  const std::string group_name = g->gr_name;
  // A home for the owner's daemon: its log and socket directory, reachable by the group.
  const std::string home = dir_ / "owner";
  ASSERT_EQ(::mkdir(home.c_str(), 0750), 0);
  ASSERT_EQ(::chown(home.c_str(), owner.uid(), owner.gid()), 0);
  ASSERT_EQ(::chmod(dir_.path().c_str(), 0755), 0);
  DaemonProcess d(dir_,
                  {"--group", group_name, "--mem", mem_for_slots(400, kCtBlockBytes), "--disk",
                   "0", store_},
                  "owner/d", [&] {
                    return ::setgroups(0, nullptr) == 0 && ::setgid(owner.gid()) == 0 &&
                           ::setuid(owner.uid()) == 0;
                  });
  // Not wait_ready(): this process (root) is not in the group, so its client would not
  // trust the owner's directory; the log says when the daemon listens.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while (d.log().find("listening on") == std::string::npos && d.running() &&
         std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ASSERT_NE(d.log().find("listening on"), std::string::npos) << d.log();
  const std::string store = store_;
  ChildProcess client([&](int fd) {
    return acquire_root_as(member, d.socket(), store, fd, owner.gid());
  });
  std::string msg = client.read_all(std::chrono::seconds(15));
  EXPECT_EQ(client.wait(std::chrono::seconds(15)), 0) << msg << "\n" << d.log();
  // The refusals (a daemon whose uid does not own its directory, and the rest) are
  // SocketTrust.* in security_test.cc.
  EXPECT_EQ(d.stop(), 0);
}

}  // namespace
}  // namespace voltree
