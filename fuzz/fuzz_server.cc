// A live voltreed on hostile connections: the daemon (daemon/daemon.h, every part real: the
// catalogue serving the test data's CT crop, the shared segment, workers, the request loop
// in its own thread) and, per input, one connection that sends the input's bytes as they
// are, half-closes, and reads until the daemon closes it. So the server's state machine
// (Server::process_input, the handlers, leases, pins, the cache and the workers behind an
// acquire) sees any byte stream, in any order of messages. The daemon must answer or close
// every connection (a connection left open after the client's EOF is a finding: abort) and
// never crash; leaks and ASan/UBSan reports are findings as in every target.
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <spdlog/spdlog.h>

#include <cerrno>
#include <csignal>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>
#include <thread>

#include "daemon/daemon.h"

using namespace voltree;

namespace {

struct LiveDaemon {
  std::string socket;
  std::unique_ptr<daemon::Daemon> daemon;
  std::thread loop;
};

LiveDaemon& live() {
  static LiveDaemon* d = [] {
    std::signal(SIGPIPE, SIG_IGN);
    spdlog::set_level(spdlog::level::off);  // a warning per refused request otherwise
    std::error_code ec;
    const char* base = std::filesystem::is_directory("/dev/shm", ec) ? "/dev/shm" : "/tmp";
    const std::string dir = std::string(base) + "/voltree-fuzz-server-" + std::to_string(::getpid());
    std::filesystem::create_directories(dir);
    ::chmod(dir.c_str(), 0700);
    auto* l = new LiveDaemon;
    daemon::DaemonOptions o;
    o.stores = {VOLTREE_FUZZ_STORE};
    o.socket_path = dir + "/voltreed.sock";
    o.mem_bytes = 16ull << 20;
    o.workers = 1;
    o.prefault = false;
    o.prefetch = true;
    o.handshake_timeout_ms = 2000;
    auto started = daemon::Daemon::Start(o);
    if (!started.ok()) {
      std::fprintf(stderr, "fuzz_server: %s\n", started.status().ToString().c_str());
      std::abort();
    }
    l->socket = o.socket_path;
    l->daemon = std::move(started).value();
    l->loop = std::thread([l] { (void)l->daemon->run(-1); });
    return l;
  }();
  return *d;
}

// Everything the daemon sends until it closes; aborts when it keeps a half-closed
// connection open (it must close once the client's EOF is read).
void drain(int fd) {
  char buf[1 << 16];
  for (;;) {
    pollfd p{fd, POLLIN, 0};
    const int r = ::poll(&p, 1, 10000);
    if (r == 0) {
      std::fprintf(stderr, "fuzz_server: the daemon kept a half-closed connection open 10 s\n");
      std::abort();
    }
    if (r < 0) {
      if (errno == EINTR) continue;
      return;
    }
    const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
    if (n <= 0) return;
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  LiveDaemon& d = live();
  const int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) std::abort();
  sockaddr_un addr{};
  addr.sun_family = AF_UNIX;
  std::strncpy(addr.sun_path, d.socket.c_str(), sizeof(addr.sun_path) - 1);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
    std::fprintf(stderr, "fuzz_server: connect: %s\n", std::strerror(errno));
    std::abort();
  }
  // The daemon may close before it has read everything (a protocol error): then the rest
  // is not sent. Its replies are read meanwhile, so that neither side blocks on a full
  // socket buffer.
  size_t sent = 0;
  while (sent < size) {
    pollfd p{fd, POLLOUT | POLLIN, 0};
    if (::poll(&p, 1, 10000) <= 0) break;
    if (p.revents & POLLIN) {
      char buf[1 << 16];
      const ssize_t n = ::recv(fd, buf, sizeof buf, MSG_DONTWAIT);
      if (n == 0) break;
    }
    if (p.revents & (POLLERR | POLLHUP)) break;
    if (p.revents & POLLOUT) {
      const ssize_t n = ::send(fd, data + sent, size - sent, MSG_NOSIGNAL | MSG_DONTWAIT);
      if (n < 0 && errno != EAGAIN && errno != EINTR) break;
      if (n > 0) sent += static_cast<size_t>(n);
    }
  }
  ::shutdown(fd, SHUT_WR);
  drain(fd);
  ::close(fd);
  return 0;
}
