// Issue 17 items 6 and 7, on real daemons, real sockets and real files: another local
// user cannot put a fake daemon behind a socket we use (the socket's directory is checked
// by the daemon and the client, and the client checks the daemon's uid and its segment's
// owner), and cannot make the daemon overwrite a file through its spill directory.
// The tests that need a second uid need root (CI runs as root) and skip without it; a uid
// with no passwd entry (54321) is enough, since only the number is checked.
#include <gtest/gtest.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "daemon/segment.h"
#include "integration/daemon_harness.h"

namespace voltree {
namespace {

using namespace testing_daemon;
namespace wire = client::wire;

constexpr uid_t kOtherUid = 54321;
constexpr uint64_t kCtBlockBytes = 34 * 34 * 34 * 2;

// A listening socket bound at `path` (non-blocking, so that an empty accept queue can be
// seen), or -1.
int listen_at(const std::string& path) {
  int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
  sockaddr_un a{};
  a.sun_family = AF_UNIX;
  std::strncpy(a.sun_path, path.c_str(), sizeof(a.sun_path) - 1);
  if (fd < 0 || ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) != 0 ||
      ::listen(fd, 4) != 0) {
    if (fd >= 0) ::close(fd);
    return -1;
  }
  return fd;
}

// Whether anyone connected to the listener (the client must refuse before connecting).
bool someone_connected(int listen_fd) {
  int c = ::accept4(listen_fd, nullptr, nullptr, SOCK_CLOEXEC);
  if (c >= 0) ::close(c);
  return c >= 0;
}

// Waits until the daemon exits by itself; its exit code, or -1 if it was still running.
int exit_code(DaemonProcess& d, std::chrono::seconds timeout = std::chrono::seconds(30)) {
  auto deadline = std::chrono::steady_clock::now() + timeout;
  while (d.running() && std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  return d.running() ? -1 : d.stop();
}

class SocketTrust : public ::testing::Test {
 protected:
  void SetUp() override {
    store_ = ct_store(32);
    ASSERT_FALSE(store_.empty());
  }
  // A daemon whose socket is `sub`/d.sock; expected to refuse to start.
  std::unique_ptr<DaemonProcess> daemon_in(const std::string& sub) {
    return std::make_unique<DaemonProcess>(
        dir_, std::vector<std::string>{"--mem", mem_for_slots(100, kCtBlockBytes), "--disk", "0", store_},
        sub + "/d");
  }
  TempDir dir_;
  std::string store_;
};

TEST_F(SocketTrust, AWorldWritableSocketDirectoryIsRefused) {
  const std::string open_dir = dir_ / "open";
  ASSERT_EQ(::mkdir(open_dir.c_str(), 0700), 0);
  ASSERT_EQ(::chmod(open_dir.c_str(), 0777), 0);
  auto d = daemon_in("open");
  EXPECT_EQ(exit_code(*d), 1);
  const std::string log = d->log();
  EXPECT_NE(log.find("socket directory " + open_dir + " is writable by every user"),
            std::string::npos) << log;
  EXPECT_NE(log.find("chmod go-w " + open_dir), std::string::npos) << log;
  EXPECT_FALSE(std::filesystem::exists(open_dir + "/d.sock"));

  int l = listen_at(open_dir + "/x.sock");
  ASSERT_GE(l, 0);
  auto c = client::Client::Connect(open_dir + "/x.sock", std::chrono::milliseconds(2000));
  ASSERT_FALSE(c.ok());
  EXPECT_NE(c.status().message().find("writable by every user"), std::string::npos)
      << c.status().ToString();
  EXPECT_FALSE(someone_connected(l)) << "the client connected before checking";
  ::close(l);
}

TEST_F(SocketTrust, ASymlinkedSocketDirectoryIsRefused) {
  const std::string real = dir_ / "real", link = dir_ / "link";
  ASSERT_EQ(::mkdir(real.c_str(), 0700), 0);
  ASSERT_EQ(::symlink(real.c_str(), link.c_str()), 0);
  auto d = daemon_in("link");
  EXPECT_EQ(exit_code(*d), 1);
  EXPECT_NE(d->log().find("socket directory " + link + " is a symbolic link"), std::string::npos)
      << d->log();
  EXPECT_FALSE(std::filesystem::exists(real + "/d.sock"));

  int l = listen_at(real + "/x.sock");
  ASSERT_GE(l, 0);
  auto c = client::Client::Connect(link + "/x.sock", std::chrono::milliseconds(2000));
  ASSERT_FALSE(c.ok());
  EXPECT_NE(c.status().message().find("is a symbolic link"), std::string::npos)
      << c.status().ToString();
  EXPECT_FALSE(someone_connected(l));
  ::close(l);
}

// The issue's attack: another user pre-creates the socket directory (/tmp/voltree-0/ for
// root) and serves a fake daemon in it. Neither voltreed nor the tools use it.
TEST_F(SocketTrust, AnotherUsersSocketDirectoryIsRefused) {
  if (::geteuid() != 0) GTEST_SKIP() << "needs root to give a directory to another uid";
  const std::string squat = dir_ / "squat";
  ASSERT_EQ(::mkdir(squat.c_str(), 0755), 0);
  ASSERT_EQ(::chown(squat.c_str(), kOtherUid, kOtherUid), 0);
  auto d = daemon_in("squat");
  EXPECT_EQ(exit_code(*d), 1);
  const std::string why = "socket directory " + squat + " belongs to uid 54321";
  EXPECT_NE(d->log().find(why), std::string::npos) << d->log();

  int l = listen_at(squat + "/voltreed.sock");
  ASSERT_GE(l, 0);
  auto c = client::Client::Connect(squat + "/voltreed.sock", std::chrono::milliseconds(2000));
  ASSERT_FALSE(c.ok());
  EXPECT_NE(c.status().message().find(why), std::string::npos) << c.status().ToString();
  // `voltree stat` on that default socket says so and what to do.
  int rc = 0;
  std::string out = capture("VOLTREE_SOCKET=" + squat + "/voltreed.sock " + voltree_bin() +
                                " stat 2>&1",
                            &rc);
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find(why), std::string::npos) << out;
  EXPECT_NE(out.find("remove it"), std::string::npos) << out;
  EXPECT_FALSE(someone_connected(l));
  ::close(l);
}

// A fake daemon of another uid in a directory that passes the checks (here: root's, the
// socket bound by root; SO_PEERCRED reports who called listen()). It names a segment it
// made itself. Before the check the client attached that forged segment and said ok.
TEST_F(SocketTrust, ADaemonOfAnotherUserIsNotTrusted) {
  if (::geteuid() != 0) GTEST_SKIP() << "needs root to run a process as another uid";
  const std::string sock = dir_ / "fake.sock";
  ChildProcess fake([&](int fd) {
    int s = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un a{};
    a.sun_family = AF_UNIX;
    std::strncpy(a.sun_path, sock.c_str(), sizeof(a.sun_path) - 1);
    if (s < 0 || ::bind(s, reinterpret_cast<sockaddr*>(&a), sizeof(a)) != 0) return 10;
    if (::setresgid(kOtherUid, kOtherUid, kOtherUid) != 0 ||
        ::setresuid(kOtherUid, kOtherUid, kOtherUid) != 0) {
      return 20;
    }
    daemon::Segment::Options so;
    so.slot_count = 16;
    so.slot_bytes = 4096;
    so.prefault = false;
    auto seg = daemon::Segment::Create(wire::segment_name(kOtherUid, ::getpid()), so);
    if (!seg.ok() || ::listen(s, 4) != 0) return 21;
    write_all(fd, "R", 1);
    int c = ::accept4(s, nullptr, nullptr, SOCK_CLOEXEC);
    if (c < 0) return 22;
    std::vector<uint8_t> hello(64);
    (void)::recv(c, hello.data(), hello.size(), 0);
    std::vector<uint8_t> reply;
    wire::Writer w(&reply);
    wire::HelloReply rep;
    rep.daemon_pid = static_cast<uint32_t>(::getpid());
    rep.segment_name = (*seg)->name();
    rep.segment_bytes = (*seg)->bytes();
    wire::encode(w, 1, rep);
    (void)::send(c, reply.data(), reply.size(), MSG_NOSIGNAL);
    while (::recv(c, hello.data(), hello.size(), 0) > 0) {
    }
    return 0;  // the segment is unlinked on the way out
  });
  ASSERT_EQ(fake.read_n(1, std::chrono::seconds(20)), "R");
  auto c = client::Client::Connect(sock, std::chrono::milliseconds(3000));
  EXPECT_FALSE(c.ok()) << "the client attached the segment of a daemon running as uid 54321";
  if (!c.ok()) {
    EXPECT_NE(c.status().message().find("runs as uid 54321, not as you (uid 0) or root"),
              std::string::npos) << c.status().ToString();
  }
  c = Status::Unavailable("closed");  // the fake sees the client go and exits
  EXPECT_EQ(fake.wait(std::chrono::seconds(20)), 0);
  ::unlink(("/dev/shm" + wire::segment_name(kOtherUid, fake.pid())).c_str());
}

// Item 7 through the daemon: a blocks.dat symlink planted in the spill dir used to have its
// target truncated and formatted. The daemon says why it cannot have that disk tier: with
// --disk or --spill-dir given it does not start (exit 1); with the default tier it runs
// without one.
TEST_F(SocketTrust, APlantedSpillFileSymlinkIsNotFollowed) {
  const std::string spill = dir_ / "spill", target = dir_ / "precious";
  ASSERT_EQ(::mkdir(spill.c_str(), 0700), 0);
  { std::ofstream(target) << "do not overwrite"; }
  ASSERT_EQ(::symlink(target.c_str(), (spill + "/blocks.dat").c_str()), 0);
  auto intact = [&] {
    std::ifstream f(target);
    std::stringstream s;
    s << f.rdbuf();
    return s.str() == "do not overwrite";
  };
  {
    DaemonProcess d(dir_, {"--mem", mem_for_slots(100, kCtBlockBytes), "--disk", "16M", "--spill-dir", spill, store_});
    EXPECT_FALSE(d.wait_ready()) << "started without the disk tier it was given";
    EXPECT_EQ(d.stop(), 1);
    EXPECT_NE(d.log().find(spill + "/blocks.dat is a symbolic link"), std::string::npos) << d.log();
    EXPECT_TRUE(intact());
  }
  // The default tier's folder ($XDG_CACHE_HOME/voltree/spill) holding the same symlink.
  const std::string cache = dir_ / "cache";
  ASSERT_EQ(::mkdir(cache.c_str(), 0700), 0);
  ASSERT_EQ(::mkdir((cache + "/voltree").c_str(), 0700), 0);
  ASSERT_EQ(::mkdir((cache + "/voltree/spill").c_str(), 0700), 0);
  ASSERT_EQ(::symlink(target.c_str(), (cache + "/voltree/spill/blocks.dat").c_str()), 0);
  ASSERT_EQ(::setenv("XDG_CACHE_HOME", cache.c_str(), 1), 0);
  DaemonProcess d(dir_, {"--mem", mem_for_slots(100, kCtBlockBytes), store_}, "default");
  ::unsetenv("XDG_CACHE_HOME");
  ASSERT_TRUE(d.wait_ready());
  EXPECT_NE(d.log().find("blocks.dat is a symbolic link"), std::string::npos) << d.log();
  EXPECT_NE(d.log().find("running without one"), std::string::npos) << d.log();
  EXPECT_TRUE(intact());
  EXPECT_EQ(d.stop(), 0);
}

}  // namespace
}  // namespace voltree
