// Test harness for the daemon and client suites: temp dirs, stores imported with the
// built `voltree import`, real voltreed processes, and forked client processes — all
// bounded in time and cleaned up (processes killed, segments removed) by destructors.
#pragma once

#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "client/client.h"
#include "client/protocol.h"

namespace voltree::testing_daemon {

inline std::string voltree_bin() { return std::string(VOLTREE_BIN_DIR) + "/tools/voltree"; }
inline std::string voltreed_bin() { return std::string(VOLTREE_BIN_DIR) + "/daemon/voltreed"; }
inline std::string samples_dir() { return std::string(VOLTREE_SOURCE_DIR) + "/data/samples"; }

class TempDir {
 public:
  TempDir() {
    char t[] = "/tmp/voltree-daemon-test-XXXXXX";
    const char* p = ::mkdtemp(t);
    path_ = p ? p : "";
    if (p) ::chmod(p, 0755);
  }
  ~TempDir() {
    std::error_code ec;
    if (!path_.empty()) std::filesystem::remove_all(path_, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::string& path() const { return path_; }
  std::string operator/(const std::string& name) const { return path_ + "/" + name; }

 private:
  std::string path_;
};

// Runs a shell command; returns its exit status.
inline int run(const std::string& cmd) {
  int s = std::system(cmd.c_str());
  return WIFEXITED(s) ? WEXITSTATUS(s) : 128;
}

// Runs a shell command; returns its stdout and sets *rc to its exit status.
inline std::string capture(const std::string& cmd, int* rc) {
  std::string out;
  FILE* f = ::popen(cmd.c_str(), "r");
  if (!f) return out;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof(buf), f)) > 0) out.append(buf, n);
  int s = ::pclose(f);
  *rc = WIFEXITED(s) ? WEXITSTATUS(s) : 128;
  return out;
}

// The CT head imported once per test binary with the given block size (32 -> 293 nodes,
// 16 -> 2,341 nodes). Fails the calling test if the sample or the binary is missing.
inline std::string ct_store(int block = 32) {
  static TempDir* dir = new TempDir();  // removed at exit by the destructor below
  static struct Cleanup {
    ~Cleanup() { delete dir; }
  } cleanup;
  static std::map<int, std::string> made;
  auto it = made.find(block);
  if (it != made.end()) return it->second;
  const std::string raw = samples_dir() + "/cranium.raw";
  if (!std::filesystem::exists(raw)) {
    ADD_FAILURE() << raw << " is missing: run scripts/fetch-samples.sh";
    return "";
  }
  const std::string out = (*dir) / ("ct" + std::to_string(block) + ".voltree");
  const std::string cmd = voltree_bin() + " import " + raw +
                          " --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5 --block " +
                          std::to_string(block) + " -q -o " + out + " > " + out +
                          ".log 2>&1";
  if (run(cmd) != 0) {
    ADD_FAILURE() << "import failed: " << cmd;
    return "";
  }
  made[block] = out;
  return out;
}

// A voltreed process. Started with the given arguments plus --socket; stop() sends
// SIGTERM and waits; the destructor kills a daemon still running and removes its segment.
class DaemonProcess {
 public:
  // become, when given, runs in the child before the exec (e.g. to drop to another user);
  // the child exits 126 when it returns false.
  DaemonProcess(const TempDir& dir, std::vector<std::string> args, std::string name = "d",
                const std::function<bool()>& become = nullptr)
      : socket_(dir / (name + ".sock")), log_(dir / (name + ".log")) {
    args.insert(args.begin(), {"--socket", socket_});
    pid_ = ::fork();
    if (pid_ == 0) {
      int fd = ::open(log_.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
      if (fd >= 0) {
        ::dup2(fd, 1);
        ::dup2(fd, 2);
      }
      if (become && !become()) ::_exit(126);
      std::vector<char*> argv;
      std::string bin = voltreed_bin();
      argv.push_back(bin.data());
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      ::execv(bin.c_str(), argv.data());
      ::_exit(127);
    }
  }
  ~DaemonProcess() {
    if (running()) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
      // A daemon killed with -9 leaves its segment; do not leave it in /dev/shm.
      std::string seg = "/dev/shm" + client::wire::segment_name(::geteuid(), pid_);
      ::unlink(seg.c_str());
    }
  }
  DaemonProcess(const DaemonProcess&) = delete;
  DaemonProcess& operator=(const DaemonProcess&) = delete;

  pid_t pid() const { return pid_; }
  const std::string& socket() const { return socket_; }
  std::string log() const {
    std::ifstream f(log_);
    std::stringstream s;
    s << f.rdbuf();
    return s.str();
  }
  bool running() {
    if (pid_ <= 0 || exited_) return false;
    int st;
    pid_t r = ::waitpid(pid_, &st, WNOHANG);
    if (r == pid_) {
      exited_ = true;
      status_ = st;
      return false;
    }
    return true;
  }

  // Waits until the daemon answers a hello (it pre-faults its segment first).
  ::testing::AssertionResult wait_ready(std::chrono::seconds timeout = std::chrono::seconds(30)) {
    auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      if (!running()) {
        return ::testing::AssertionFailure() << "voltreed exited; log:\n" << log();
      }
      auto c = client::Client::Connect(socket_, std::chrono::milliseconds(1000));
      if (c.ok()) return ::testing::AssertionSuccess();
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return ::testing::AssertionFailure() << "voltreed did not answer in time; log:\n" << log();
  }

  // SIGTERM, then waits; returns the exit code (or -1 if it had to be killed).
  int stop(std::chrono::seconds timeout = std::chrono::seconds(20)) {
    if (!running()) return exited_ && WIFEXITED(status_) ? WEXITSTATUS(status_) : -1;
    ::kill(pid_, SIGTERM);
    auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      if (!running()) return WIFEXITED(status_) ? WEXITSTATUS(status_) : -1;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    ::kill(pid_, SIGKILL);
    ::waitpid(pid_, nullptr, 0);
    exited_ = true;
    return -1;
  }

 private:
  std::string socket_, log_;
  pid_t pid_ = -1;
  bool exited_ = false;
  int status_ = 0;
};

// A forked child running fn(write_fd); its exit code is fn's result. The parent reads
// what the child writes with read_all(). Killed by the destructor if still running.
class ChildProcess {
 public:
  explicit ChildProcess(const std::function<int(int fd)>& fn) {
    int p[2];
    if (::pipe(p) != 0) return;
    pid_ = ::fork();
    if (pid_ == 0) {
      ::close(p[0]);
      int rc = 1;
      try {
        rc = fn(p[1]);
      } catch (...) {
        rc = 99;
      }
      ::close(p[1]);
      ::_exit(rc);  // no atexit handlers, no static destructors of the test binary
    }
    ::close(p[1]);
    fd_ = p[0];
  }
  ~ChildProcess() {
    if (pid_ > 0 && !done_) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
    if (fd_ >= 0) ::close(fd_);
  }
  pid_t pid() const { return pid_; }
  int fd() const { return fd_; }

  // Reads exactly n bytes (or fewer at EOF / timeout).
  std::string read_n(size_t n, std::chrono::milliseconds timeout) {
    std::string out;
    auto deadline = std::chrono::steady_clock::now() + timeout;
    while (out.size() < n && std::chrono::steady_clock::now() < deadline) {
      char buf[65536];
      fd_set rs;
      FD_ZERO(&rs);
      FD_SET(fd_, &rs);
      timeval tv{0, 20000};
      if (::select(fd_ + 1, &rs, nullptr, nullptr, &tv) <= 0) continue;
      ssize_t r = ::read(fd_, buf, std::min(sizeof(buf), n - out.size()));
      if (r <= 0) break;
      out.append(buf, static_cast<size_t>(r));
    }
    return out;
  }
  std::string read_all(std::chrono::milliseconds timeout) {
    return read_n(static_cast<size_t>(-1) / 2, timeout);
  }
  // Waits for the exit code (-1 on timeout or signal).
  int wait(std::chrono::milliseconds timeout) {
    auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      int st;
      if (::waitpid(pid_, &st, WNOHANG) == pid_) {
        done_ = true;
        return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    return -1;
  }
  void kill9() {
    ::kill(pid_, SIGKILL);
    ::waitpid(pid_, nullptr, 0);
    done_ = true;
  }

 private:
  pid_t pid_ = -1;
  int fd_ = -1;
  bool done_ = false;
};

inline void write_all(int fd, const void* p, size_t n) {
  const char* c = static_cast<const char*>(p);
  while (n > 0) {
    ssize_t w = ::write(fd, c, n);
    if (w <= 0) return;
    c += w;
    n -= static_cast<size_t>(w);
  }
}

// One counter of the daemon, or UINT64_MAX if it cannot be read.
inline uint64_t stat(client::Client& c, const std::string& name) {
  auto s = c.stats();
  if (!s.ok()) return UINT64_MAX;
  for (const auto& [k, v] : *s) {
    if (k == name) return v;
  }
  return UINT64_MAX;
}

// Polls a counter until pred(value) holds or the timeout passes; returns the last value.
inline uint64_t wait_stat(client::Client& c, const std::string& name,
                          const std::function<bool(uint64_t)>& pred,
                          std::chrono::milliseconds timeout = std::chrono::milliseconds(10000)) {
  auto deadline = std::chrono::steady_clock::now() + timeout;
  uint64_t v = stat(c, name);
  while (!pred(v) && std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
    v = stat(c, name);
  }
  return v;
}

// A bare socket to the daemon, for sending what the client library never would.
class RawConnection {
 public:
  explicit RawConnection(const std::string& socket_path) {
    fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un a{};
    a.sun_family = AF_UNIX;
    std::strncpy(a.sun_path, socket_path.c_str(), sizeof(a.sun_path) - 1);
    connected_ = ::connect(fd_, reinterpret_cast<sockaddr*>(&a), sizeof(a)) == 0;
  }
  ~RawConnection() {
    if (fd_ >= 0) ::close(fd_);
  }
  bool connected() const { return connected_; }
  bool send(const std::vector<uint8_t>& b) {
    return ::send(fd_, b.data(), b.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(b.size());
  }
  // Reads until the daemon closes (true) or the timeout passes (false); *got receives
  // everything read.
  bool read_until_closed(std::vector<uint8_t>* got, std::chrono::milliseconds timeout) {
    auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      fd_set rs;
      FD_ZERO(&rs);
      FD_SET(fd_, &rs);
      timeval tv{0, 20000};
      if (::select(fd_ + 1, &rs, nullptr, nullptr, &tv) <= 0) continue;
      uint8_t buf[4096];
      ssize_t r = ::recv(fd_, buf, sizeof(buf), 0);
      if (r <= 0) return true;
      got->insert(got->end(), buf, buf + r);
    }
    return false;
  }
  // Reads one whole frame (false on timeout or close).
  bool read_frame(client::wire::FrameHeader* h, std::vector<uint8_t>* payload,
                  std::chrono::milliseconds timeout) {
    auto deadline = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < deadline) {
      if (buf_.size() >= client::wire::kFrameHeaderBytes) {
        if (!client::wire::parse_frame_header(buf_.data(), h)) return false;
        size_t total = client::wire::kFrameHeaderBytes + h->length;
        if (buf_.size() >= total) {
          payload->assign(buf_.begin() + client::wire::kFrameHeaderBytes, buf_.begin() + total);
          buf_.erase(buf_.begin(), buf_.begin() + static_cast<ptrdiff_t>(total));
          return true;
        }
      }
      fd_set rs;
      FD_ZERO(&rs);
      FD_SET(fd_, &rs);
      timeval tv{0, 20000};
      if (::select(fd_ + 1, &rs, nullptr, nullptr, &tv) <= 0) continue;
      uint8_t b[4096];
      ssize_t r = ::recv(fd_, b, sizeof(b), 0);
      if (r <= 0) return false;
      buf_.insert(buf_.end(), b, b + r);
    }
    return false;
  }

 private:
  int fd_ = -1;
  bool connected_ = false;
  std::vector<uint8_t> buf_;
};

// 64-bit FNV-1a: a content hash for comparing blocks across processes.
inline uint64_t fnv1a(const void* p, size_t n) {
  const auto* b = static_cast<const uint8_t*>(p);
  uint64_t h = 1469598103934665603ull;
  for (size_t i = 0; i < n; ++i) h = (h ^ b[i]) * 1099511628211ull;
  return h;
}

// --mem for a segment of about n slots of the store's blocks.
inline std::string mem_for_slots(uint32_t n, uint64_t block_bytes) {
  uint64_t stride = (block_bytes + 63) / 64 * 64;
  return std::to_string(2 * 4096 + uint64_t{n} * (stride + sizeof(client::wire::SlotInfo)) + 100);
}

}  // namespace voltree::testing_daemon
