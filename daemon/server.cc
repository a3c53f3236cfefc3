#include "daemon/server.h"

#include <grp.h>
#include <pwd.h>
#include <fcntl.h>
#include <sys/epoll.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <optional>

#include <spdlog/spdlog.h>

#include "storage/secure_dir.h"

namespace voltree::daemon {

namespace wire = client::wire;

namespace {
// epoll tags below the first connection id.
constexpr uint64_t kTagListen = 1, kTagWorkers = 2, kTagStop = 3, kTagWake = 4;
constexpr size_t kReadChunk = 64 * 1024;
constexpr int kReadsPerEvent = 4;  // then let other connections have a turn
constexpr int kDrainMs = 1000;     // a closed connection's queued output gets this long

int64_t unix_seconds() {
  return std::chrono::duration_cast<std::chrono::seconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

bool answers(const sockaddr_un& addr) {
  int probe = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  bool live = probe >= 0 &&
              ::connect(probe, reinterpret_cast<const sockaddr*>(&addr), sizeof(addr)) == 0;
  if (probe >= 0) ::close(probe);
  return live;
}

// The directories it creates are 0700, or 0750 and owned by `group` (members must be able
// to reach the socket); an existing directory is left as it is.
Status make_dirs(const std::filesystem::path& dir, gid_t group) {
  if (dir.empty() || std::filesystem::exists(dir)) return Status::Ok();
  RETURN_IF_ERROR(make_dirs(dir.parent_path(), group));
  const bool grouped = group != static_cast<gid_t>(-1);
  if (::mkdir(dir.c_str(), 0700) != 0) {
    if (errno == EEXIST) return Status::Ok();
    return Status::IoError("mkdir " + dir.string() + ": " + std::strerror(errno));
  }
  if (grouped) {
    if (::chown(dir.c_str(), static_cast<uid_t>(-1), group) != 0) {
      return Status::IoError("chown " + dir.string() + " to the group: " + std::strerror(errno));
    }
    // After the chown: the mode is not subject to the umask here.
    if (::chmod(dir.c_str(), 0750) != 0) {
      return Status::IoError("chmod " + dir.string() + ": " + std::strerror(errno));
    }
  }
  return Status::Ok();
}

size_t queued(const std::vector<uint8_t>& out, size_t sent) { return out.size() - sent; }

// An error frame written straight to a socket about to be closed (best effort).
void send_error_frame(int fd, Status::Code code, const std::string& why) {
  std::vector<uint8_t> msg;
  client::wire::Writer w(&msg);
  client::wire::encode_error(w, 0, static_cast<uint32_t>(code), why);
  ssize_t s = ::send(fd, msg.data(), msg.size(), MSG_NOSIGNAL | MSG_DONTWAIT);
  (void)s;  // the peer may be gone already; it is closed either way
}
}  // namespace

Server::Server(ServerOptions options, Catalogue& catalogue, Segment& segment,
               DiskTier* disk, WorkerPool& workers, Cache::Options cache_options)
    : opt_(std::move(options)),
      catalogue_(catalogue),
      segment_(segment),
      disk_(disk),
      workers_(workers),
      cache_(segment, catalogue, disk, workers, *this, std::move(cache_options)) {
  started_ = unix_seconds();
  wake_fd_ = ::eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
  if (wake_fd_ < 0) spdlog::error("eventfd: {}; request_stop() will not wake the loop", std::strerror(errno));
  reserve_fd_ = ::open("/dev/null", O_RDONLY | O_CLOEXEC);
  scratch_.resize(kReadChunk);
  // Leases hold their blocks and the ancestors their rebuilds pin (cut_ancestors); the
  // reserve is for what else is in flight: the slots being filled for jobs of released
  // leases and for prefetch, and their parents.
  // Counted in bytes, whatever the classes (daemon/README.md, "Slot size classes"): in
  // chunks, which the largest class fills one slot a chunk.
  const uint32_t chunks = segment_.chunk_count();
  const uint32_t reserve = std::min(chunks / 2, chunks / 16 + 2 * cache_.max_inflight());
  capacity_ = std::max<uint64_t>(uint64_t{chunks - reserve} * segment_.plan().chunk_bytes, 1);
  publish_capacity();
}

Server::~Server() {
  std::vector<uint64_t> ids;
  for (auto& [id, c] : conns_) ids.push_back(id);
  for (uint64_t id : ids) close_connection(id, /*force=*/true);
  if (listen_fd_ >= 0) {
    ::close(listen_fd_);
    struct stat st;
    if (::stat(opt_.socket_path.c_str(), &st) == 0 && st.st_ino == socket_inode_) {
      ::unlink(opt_.socket_path.c_str());
    }
  }
  if (epoll_fd_ >= 0) ::close(epoll_fd_);
  if (wake_fd_ >= 0) ::close(wake_fd_);
  if (reserve_fd_ >= 0) ::close(reserve_fd_);
}

// ---- socket --------------------------------------------------------------------------

Status Server::listen() {
  const std::string& path = opt_.socket_path;
  sockaddr_un addr{};
  addr.sun_family = AF_UNIX;
  if (path.empty() || path.size() >= sizeof(addr.sun_path)) {
    return Status::InvalidArgument("socket path '" + path + "' is empty or too long");
  }
  std::memcpy(addr.sun_path, path.c_str(), path.size() + 1);
  RETURN_IF_ERROR(make_dirs(std::filesystem::path(path).parent_path(),
                            opt_.group_access ? opt_.group : static_cast<gid_t>(-1)));
  RETURN_IF_ERROR(check_socket_dir(path));

  struct stat st;
  if (::lstat(path.c_str(), &st) == 0) {
    if (!S_ISSOCK(st.st_mode)) return Status::IoError(path + " exists and is not a socket");
    if (answers(addr)) return Status::Unavailable(path + " is taken: a program listens on it (another voltreed, or not a "
                                                 "voltreed at all); stop it or give another --socket");
    ::unlink(path.c_str());  // stale: its daemon died
  }
  listen_fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
  if (listen_fd_ < 0) return Status::IoError(std::string("socket: ") + std::strerror(errno));
  if (::bind(listen_fd_, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0) {
    return Status::IoError("bind " + path + ": " + std::strerror(errno));
  }
  if (::chmod(path.c_str(), opt_.group_access ? 0660 : 0600) != 0) {
    return Status::IoError("chmod " + path + ": " + std::strerror(errno));
  }
  if (opt_.group_access && opt_.group != static_cast<gid_t>(-1) &&
      ::chown(path.c_str(), static_cast<uid_t>(-1), opt_.group) != 0) {
    return Status::IoError("chown " + path + " to the group: " + std::strerror(errno));
  }
  if (::stat(path.c_str(), &st) == 0) socket_inode_ = st.st_ino;
  if (::listen(listen_fd_, 128) != 0) {
    return Status::IoError("listen " + path + ": " + std::strerror(errno));
  }
  return Status::Ok();
}

bool socket_in_use(const std::string& path) {
  sockaddr_un addr{};
  addr.sun_family = AF_UNIX;
  if (path.size() >= sizeof(addr.sun_path)) return false;
  std::memcpy(addr.sun_path, path.c_str(), path.size() + 1);
  return answers(addr);
}

bool Server::peer_allowed(uid_t uid, gid_t gid) const {
  // Root may connect to any user's daemon: it could read the segment anyway.
  if (uid == ::geteuid() || uid == 0) return true;
  if (!opt_.group_access || opt_.group == static_cast<gid_t>(-1)) return false;
  if (gid == opt_.group) return true;
  // Supplementary groups of the peer's user.
  passwd pw{}, *res = nullptr;
  std::vector<char> buf(16384);
  if (::getpwuid_r(uid, &pw, buf.data(), buf.size(), &res) != 0 || !res) return false;
  int n = 64;
  std::vector<gid_t> groups(static_cast<size_t>(n));
  if (::getgrouplist(pw.pw_name, pw.pw_gid, groups.data(), &n) < 0) {
    groups.resize(static_cast<size_t>(n));
    if (::getgrouplist(pw.pw_name, pw.pw_gid, groups.data(), &n) < 0) return false;
  }
  for (int i = 0; i < n; ++i) {
    if (groups[static_cast<size_t>(i)] == opt_.group) return true;
  }
  return false;
}

void Server::refuse(int fd, const std::string& why) {
  ++refused_;
  send_error_frame(fd, Status::Code::kUnavailable, why);
  ::close(fd);
}

bool Server::shed_one_connection(int err) {
  // Out of descriptors: the pending connection cannot be accepted, and the listener stays
  // readable, so the loop would spin on it. Give up the reserve descriptor, take the
  // connection, tell it why and close it, and take the reserve back.
  auto now = std::chrono::steady_clock::now();
  ++accept_errors_unlogged_;
  if (now >= accept_log_at_) {
    spdlog::warn("accept: {}; dropping connections while out of file descriptors ({} such "
                 "errors since the last line; at most one line per 5 s)",
                 std::strerror(err), accept_errors_unlogged_);
    accept_errors_unlogged_ = 0;
    accept_log_at_ = now + std::chrono::seconds(5);
  }
  if (reserve_fd_ < 0) reserve_fd_ = ::open("/dev/null", O_RDONLY | O_CLOEXEC);  // ENFILE before
  if (reserve_fd_ < 0) return false;
  ::close(reserve_fd_);
  reserve_fd_ = -1;
  int fd = ::accept4(listen_fd_, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC);
  if (fd >= 0) {
    refuse(fd, "voltreed is out of file descriptors; try again later");
  }
  reserve_fd_ = ::open("/dev/null", O_RDONLY | O_CLOEXEC);
  return fd >= 0;
}

void Server::park_listener(std::chrono::milliseconds for_how_long) {
  // Not polled for a moment (ENFILE, or no reserve descriptor): no busy loop meanwhile.
  epoll_event ev{};
  ev.events = 0;
  ev.data.u64 = kTagListen;
  if (::epoll_ctl(epoll_fd_, EPOLL_CTL_MOD, listen_fd_, &ev) != 0) {
    spdlog::error("epoll_ctl (listener): {}", std::strerror(errno));
    return;
  }
  listen_parked_ = true;
  listen_parked_until_ = std::chrono::steady_clock::now() + for_how_long;
}

void Server::accept_all() {
  // A bounded batch: the listener is level-triggered, so what is left comes back on the
  // next round, after the events of the connections already open (a flood of connects
  // must not starve the viewers being served, nor delay the reaping of closed ones).
  constexpr int kAcceptsPerRound = 64;
  for (int round = 0; round < kAcceptsPerRound; ++round) {
    int fd = ::accept4(listen_fd_, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC);
    if (fd < 0) {
      const int err = errno;
      if (err == EMFILE || err == ENFILE || err == ENOBUFS || err == ENOMEM) {
        if (shed_one_connection(err)) continue;
        park_listener(std::chrono::milliseconds(100));
        return;
      }
      if (err != EAGAIN && err != EWOULDBLOCK && err != EINTR && err != ECONNABORTED) {
        spdlog::warn("accept: {}", std::strerror(err));
      }
      if (err == ECONNABORTED) continue;
      return;
    }
    ucred cred{};
    socklen_t len = sizeof(cred);
    if (::getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &cred, &len) != 0 ||
        !peer_allowed(cred.uid, cred.gid)) {
      spdlog::warn("refused a connection from pid {} uid {} (only uid {}{} may connect)",
                   cred.pid, cred.uid, ::geteuid(), opt_.group_access ? " and its group" : "");
      refuse(fd, "permission denied: voltreed serves only its own user");
      continue;
    }
    if (conns_.size() >= wire::kMaxConnections) {
      spdlog::warn("refused a connection from pid {}: {} connections open", cred.pid,
                   conns_.size());
      refuse(fd, "too many connections (" + std::to_string(conns_.size()) + " open)");
      continue;
    }
    uint32_t of_uid = 0;
    for (const auto& [id, other] : conns_) of_uid += other->uid == cred.uid ? 1 : 0;
    if (of_uid >= opt_.max_connections_per_uid) {
      spdlog::warn("refused a connection from pid {} uid {}: the uid holds {} connections "
                   "(at most {})",
                   cred.pid, cred.uid, of_uid, opt_.max_connections_per_uid);
      refuse(fd, "too many connections of uid " + std::to_string(cred.uid) + " (" +
                     std::to_string(of_uid) + " open, at most " +
                     std::to_string(opt_.max_connections_per_uid) + ")");
      continue;
    }
    auto c = std::make_unique<Connection>();
    c->id = next_conn_++;
    c->fd = fd;
    c->pid = cred.pid;
    c->uid = cred.uid;
    c->accepted = std::chrono::steady_clock::now();
    epoll_event ev{};
    ev.events = EPOLLIN | EPOLLRDHUP;
    ev.data.u64 = c->id;
    if (::epoll_ctl(epoll_fd_, EPOLL_CTL_ADD, fd, &ev) != 0) {
      spdlog::warn("epoll_ctl (connection from pid {}): {}", cred.pid, std::strerror(errno));
      ::close(fd);
      continue;
    }
    spdlog::debug("connection {} from pid {}", c->id, c->pid);
    conns_.emplace(c->id, std::move(c));
  }
}

void Server::close_idle_handshakes() {
  const auto now = std::chrono::steady_clock::now();
  const auto limit = std::chrono::milliseconds(opt_.handshake_timeout_ms);
  size_t n = 0;
  for (auto& [id, c] : conns_) {
    if (!c->hello && !c->closing && !c->draining && now - c->accepted >= limit) {
      send_error(*c, 0, Status::Unavailable("no hello within " +
                                            std::to_string(opt_.handshake_timeout_ms) + " ms"));
      try_write(*c);
      c->closing = true;
      ++n;
    }
  }
  if (n > 0) {
    spdlog::warn("closed {} connection(s) that sent no hello within {} ms", n,
                 opt_.handshake_timeout_ms);
  }
}

// Whether the loop's sweep would handle a frame of c's input now: a whole one (or a bad
// header, which closes it) and reading not paused.
bool Server::has_request(const Connection& c) const {
  if (c.closing || c.reading_paused || c.in.size() < wire::kFrameHeaderBytes) return false;
  wire::FrameHeader h;
  return !wire::parse_frame_header(c.in.data(), &h) || c.in.size() >= wire::kFrameHeaderBytes + h.length;
}

// The loop's epoll timeout: 0 while a request waits in an input buffer; else no later than
// the next handshake deadline, the end of the listener's parking or a recount of the
// waiting leases.
int Server::loop_timeout(int timeout) const {
  const auto now = std::chrono::steady_clock::now();
  auto until = [&](std::chrono::steady_clock::time_point t) {
    return static_cast<int>(std::max<int64_t>(
        std::chrono::duration_cast<std::chrono::milliseconds>(t - now).count() + 1, 0));
  };
  auto tighten = [&](int ms) { timeout = timeout < 0 ? ms : std::min(timeout, ms); };
  if (listen_parked_) tighten(until(listen_parked_until_));
  if (std::chrono::steady_clock::time_point at; recount_pending(&at)) tighten(until(at));
  for (const auto& [id, c] : conns_) {
    // A request read in while the connection's reading was paused, resumed after this
    // round's sweep of such input (a write that drained it): no event will announce it.
    if (has_request(*c)) return 0;
    if (c->draining) tighten(until(c->drain_until));
    if (!c->hello) {
      tighten(until(c->accepted + std::chrono::milliseconds(opt_.handshake_timeout_ms)));
    }
  }
  return timeout;
}

// ---- loop ----------------------------------------------------------------------------

void Server::request_stop() {
  uint64_t one = 1;
  ssize_t w = ::write(wake_fd_, &one, sizeof(one));
  (void)w;
}

Status Server::run(int stop_fd) {
  epoll_fd_ = ::epoll_create1(EPOLL_CLOEXEC);
  if (epoll_fd_ < 0) return Status::IoError(std::string("epoll: ") + std::strerror(errno));
  auto add = [this](int fd, uint64_t tag) {
    epoll_event ev{};
    ev.events = EPOLLIN;
    ev.data.u64 = tag;
    return ::epoll_ctl(epoll_fd_, EPOLL_CTL_ADD, fd, &ev) == 0;
  };
  if (!add(listen_fd_, kTagListen) || !add(workers_.event_fd(), kTagWorkers) ||
      !add(wake_fd_, kTagWake) || (stop_fd >= 0 && !add(stop_fd, kTagStop))) {
    return Status::IoError(std::string("epoll_ctl: ") + std::strerror(errno));
  }
  epoll_event events[64];
  bool running = true;
  while (running) {
    // Idle: no rebuild queued or running and no cut acquired for prefetch_idle_ms (stats
    // and visibility messages do not count: a viewer publishing keeps the daemon idle).
    int timeout = -1;
    if (opt_.prefetch && !cache_.busy() && board_.version() != prefetched_version_) {
      auto quiet = std::chrono::duration_cast<std::chrono::milliseconds>(
                       std::chrono::steady_clock::now() - last_acquire_)
                       .count();
      if (quiet >= opt_.prefetch_idle_ms) {
        maybe_prefetch();
        continue;
      }
      timeout = static_cast<int>(opt_.prefetch_idle_ms - quiet);
    }
    int n = ::epoll_wait(epoll_fd_, events, 64, loop_timeout(timeout));
    if (n < 0) {
      if (errno == EINTR) continue;
      return Status::IoError(std::string("epoll_wait: ") + std::strerror(errno));
    }
    if (listen_parked_ && std::chrono::steady_clock::now() >= listen_parked_until_) {
      epoll_event ev{};
      ev.events = EPOLLIN;
      ev.data.u64 = kTagListen;
      if (::epoll_ctl(epoll_fd_, EPOLL_CTL_MOD, listen_fd_, &ev) == 0) {
        listen_parked_ = false;
      } else {
        spdlog::error("epoll_ctl (listener): {}", std::strerror(errno));
      }
    }
    close_idle_handshakes();  // with n == 0 too: a deadline may be what woke the loop
    cache_.tick();
    for (int i = 0; i < n; ++i) {
      const uint64_t tag = events[i].data.u64;
      const uint32_t what = events[i].events;
      try {
        if (tag == kTagListen) {
          accept_all();
        } else if (tag == kTagWorkers) {
          cache_.on_worker_events();  // reads the clock itself
        } else if (tag == kTagStop || tag == kTagWake) {
          running = false;
        } else {
          auto it = conns_.find(tag);
          if (it == conns_.end()) continue;
          Connection& c = *it->second;
          if (c.reading_paused && (what & (EPOLLERR | EPOLLHUP | EPOLLRDHUP))) {
            // Gone (or done sending) while its replies are backed up: level-triggered, the
            // event would come back every round while it is not read.
            c.closing = true;
            c.peer_gone = c.peer_gone || (what & (EPOLLERR | EPOLLHUP));
            if (c.draining) c.peer_gone = true;
            continue;
          }
          if (what & (EPOLLIN | EPOLLERR | EPOLLHUP | EPOLLRDHUP)) on_readable(c);
          if ((!c.closing || c.draining) && (what & EPOLLOUT)) try_write(c);
        }
      } catch (const std::exception& e) {
        // Never let anything out of the loop; a connection that caused it is closed.
        spdlog::error("request loop: {}", e.what());
        if (auto it = conns_.find(tag); it != conns_.end()) it->second->closing = true;
      }
    }
    for (auto& [id, c] : conns_) {
      // Input that waited while the connection's replies were backed up.
      if (!c->closing && !c->reading_paused && c->in.size() >= wire::kFrameHeaderBytes) {
        try {
          process_input(*c);
        } catch (const std::exception& e) {
          spdlog::error("request loop: {}", e.what());
          c->closing = true;
        }
      }
    }
    std::vector<uint64_t> closing;
    for (auto& [id, c] : conns_) {
      if (c->closing) closing.push_back(id);
    }
    for (uint64_t id : closing) close_connection(id);  // their pins go: room for others
    std::chrono::steady_clock::time_point recount_at;
    if (admit_dirty_ ||
        (recount_pending(&recount_at) && std::chrono::steady_clock::now() >= recount_at)) {
      admit_waiting();
    }
    publish_capacity();
    cache_.dispatch();
    flush_ready();
    resume_global_pauses();
  }
  spdlog::info("stopping: {} connections open", conns_.size());
  return Status::Ok();
}

void Server::maybe_prefetch() {
  const uint64_t version = board_.version();
  int budget = std::max(2 * workers_.threads(), 2);
  int queued = 0;
  for (uint32_t dsid : board_.datasets()) {
    const Dataset* ds = catalogue_.get(dsid);
    if (!ds) continue;
    std::vector<NodeId> children;
    for (const auto& [node, vis] : board_.top(dsid, 256)) {
      NodeId kids[8];
      int k = ds->store->layout().children(node, kids);
      children.insert(children.end(), kids, kids + k);
    }
    queued += cache_.prefetch(*ds, children, budget - queued);
    if (queued >= budget) break;
  }
  // Come back after these are built; stop once nothing is left to prefetch, or when
  // nothing could start (no free or cold slot: the viewers' blocks come first).
  if (queued < budget || !cache_.busy()) prefetched_version_ = version;
}

// ---- connections ---------------------------------------------------------------------

void Server::on_readable(Connection& c) {
  for (int round = 0; round < kReadsPerEvent && !c.closing && !c.reading_paused; ++round) {
    ssize_t r = ::recv(c.fd, scratch_.data(), scratch_.size(), MSG_DONTWAIT);
    if (r == 0) {
      c.closing = true;  // the client went away (or crashed): its pins go with it
      c.peer_gone = true;
      return;
    }
    if (r < 0) {
      if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) break;
      c.closing = true;
      c.peer_gone = true;
      return;
    }
    c.in.insert(c.in.end(), scratch_.data(), scratch_.data() + r);
    process_input(c);
    if (static_cast<size_t>(r) < scratch_.size()) break;
  }
}

void Server::process_input(Connection& c) {
  size_t off = 0;
  while (!c.closing && c.in.size() - off >= wire::kFrameHeaderBytes) {
    account(c);
    if (output_over(c)) {
      // The client does not read its replies (or all clients together hold too much
      // output): stop reading its requests until its output drains.
      c.reading_paused = true;
      if (out_total_ > opt_.max_output_total_bytes) {
        c.paused_global = true;
        global_paused_ = true;
      }
      update_events(c);
      break;
    }
    wire::FrameHeader h;
    if (!wire::parse_frame_header(c.in.data() + off, &h)) {
      protocol_error(c, "bad frame header (type, padding or length over " +
                            std::to_string(wire::kMaxPayloadBytes) + " bytes)");
      break;
    }
    if (c.in.size() - off < wire::kFrameHeaderBytes + h.length) break;  // need more bytes
    if (!handle(c, h, c.in.data() + off + wire::kFrameHeaderBytes)) c.closing = true;
    off += wire::kFrameHeaderBytes + h.length;
  }
  if (off > 0) c.in.erase(c.in.begin(), c.in.begin() + static_cast<ptrdiff_t>(off));
  if (!c.out.empty()) try_write(c);
}

void Server::protocol_error(Connection& c, const std::string& why) {
  ++protocol_errors_;
  spdlog::warn("connection {} (pid {}): {}; closing it", c.id, c.pid, why);
  send_error(c, 0, Status::InvalidArgument("protocol error: " + why));
  try_write(c);
  c.closing = true;
}

void Server::send_error(Connection& c, uint32_t req, const Status& s) {
  // Every refusal is in the log (a cut too large, a store not served, a limit reached), so
  // that the daemon's side of a viewer's error can be found. Protocol errors are logged by
  // protocol_error with their reason.
  if (req != 0) spdlog::warn("connection {} (pid {}): request {} refused: {}", c.id, c.pid, req, s.ToString());
  wire::Writer w(&c.out);
  wire::encode_error(w, req, static_cast<uint32_t>(s.code()), s.message());
}

bool Server::handle(Connection& c, const wire::FrameHeader& h, const uint8_t* payload) {
  wire::Reader r(payload, h.length);
  const auto type = static_cast<wire::MessageType>(h.type);
  if (!c.hello && type != wire::MessageType::kHello) {
    protocol_error(c, "the first message must be hello");
    return false;
  }
  switch (type) {
    case wire::MessageType::kHello: {
      wire::Hello m;
      if (c.hello || !wire::decode(r, &m)) {
        protocol_error(c, "malformed or repeated hello");
        return false;
      }
      if (m.version != wire::kProtocolVersion) {
        spdlog::warn("connection {} (pid {}): protocol version {} (daemon speaks {})", c.id,
                     c.pid, m.version, wire::kProtocolVersion);
        send_error(c, h.request,
                   Status::Unsupported("protocol version " + std::to_string(m.version) +
                                       "; voltreed speaks " +
                                       std::to_string(wire::kProtocolVersion)));
        try_write(c);
        return false;
      }
      c.hello = true;
      wire::HelloReply rep;
      rep.daemon_pid = static_cast<uint32_t>(::getpid());
      rep.segment_name = segment_.name();
      rep.segment_bytes = segment_.bytes();
      wire::Writer w(&c.out);
      wire::encode(w, h.request, rep);
      return true;
    }
    case wire::MessageType::kOpen: {
      wire::Open m;
      if (!wire::decode(r, &m)) {
        protocol_error(c, "malformed open");
        return false;
      }
      // current(): a store re-imported at the path since is opened anew, never served stale.
      auto found = catalogue_.current(m.path, segment_.plan());
      if (!found.ok()) {
        send_error(c, h.request, found.status());
        return true;
      }
      const Dataset* ds = *found;
      c.opened.insert(ds->id);
      wire::OpenReply rep;
      rep.dataset = ds->id;
      rep.fingerprint = ds->fingerprint;
      rep.dims = ds->store->meta().dims;
      rep.block = ds->store->meta().block;
      rep.dtype = ds->store->meta().dtype;
      rep.levels = static_cast<uint32_t>(ds->store->layout().levels());
      rep.block_bytes = ds->block_bytes;
      wire::Writer w(&c.out);
      wire::encode(w, h.request, rep);
      return true;
    }
    case wire::MessageType::kAcquire:
      return handle_acquire(c, h.request, r);
    case wire::MessageType::kRelease: {
      uint32_t lease;
      if (!wire::decode_release(r, &lease)) {
        protocol_error(c, "malformed release");
        return false;
      }
      if (!c.leases.count(lease)) {
        protocol_error(c, "release of unknown lease " + std::to_string(lease));
        return false;
      }
      release_lease(c, lease);
      return true;
    }
    case wire::MessageType::kPublishVisibility: {
      uint32_t dsid, n;
      const wire::VisibilityEntry* e;
      if (!wire::decode_visibility(r, &dsid, &e, &n)) {
        protocol_error(c, "malformed visibility (count over the bound, or a value not finite "
                          "and >= 0)");
        return false;
      }
      const Dataset* ds = catalogue_.get(dsid);
      if (!ds || !c.opened.count(dsid)) {
        protocol_error(c, "visibility for dataset " + std::to_string(dsid) + " not opened");
        return false;
      }
      for (uint32_t i = 0; i < n; ++i) {
        uint64_t node;
        std::memcpy(&node, reinterpret_cast<const uint8_t*>(e) + i * sizeof(*e), 8);
        if (!ds->geometry.exists(node)) {
          protocol_error(c, "visibility for node " + std::to_string(node) + " out of range");
          return false;
        }
      }
      board_.publish(c.id, dsid, e, n);
      ++visibility_updates_;
      return true;
    }
    case wire::MessageType::kStats: {
      if (!r.done()) {
        protocol_error(c, "malformed stats request");
        return false;
      }
      std::vector<uint64_t> v = stats_values();
      wire::Writer w(&c.out);
      w.begin(wire::MessageType::kStatsReply, h.request);
      w.u32(static_cast<uint32_t>(v.size()));
      w.raw(v.data(), v.size() * 8);
      w.end();
      return true;
    }
    default:
      protocol_error(c, "unexpected message type " + std::to_string(h.type));
      return false;
  }
}

bool Server::handle_acquire(Connection& c, uint32_t req, wire::Reader& r) {
  last_acquire_ = std::chrono::steady_clock::now();
  uint32_t dsid, n;
  const wire::CutEntry* entries;
  if (!wire::decode_acquire(r, &dsid, &entries, &n)) {
    protocol_error(c, "malformed acquire (count over " + std::to_string(wire::kMaxCutBlocks) +
                          ", size mismatch, or a priority not finite)");
    return false;
  }
  const Dataset* ds = catalogue_.get(dsid);
  if (!ds || !c.opened.count(dsid)) {
    protocol_error(c, "acquire for dataset " + std::to_string(dsid) + " not opened");
    return false;
  }
  const auto* bytes = reinterpret_cast<const uint8_t*>(entries);
  for (uint32_t i = 0; i < n; ++i) {
    uint64_t node;
    std::memcpy(&node, bytes + i * sizeof(wire::CutEntry), 8);
    if (!ds->geometry.exists(node)) {
      protocol_error(c, "acquire of node " + std::to_string(node) + " out of range");
      return false;
    }
  }
  // Well-formed requests over a resource bound are refused; the connection stays. A cut
  // that fits even if every entry were a new block needs no counting (a viewer's warm cut,
  // whose blocks are resident: no ancestors).
  cut_ancestors(*ds, entries, n, &anc_scratch_);
  const uint32_t bound = n + static_cast<uint32_t>(anc_scratch_.size());
  const uint64_t unit = cost(dsid), bound_bytes = bound * unit;
  const bool sure = waitq_.empty() && bound_bytes <= capacity_ &&
                    held_all_.weight() + bound_bytes <= capacity_ &&
                    (c.held.empty() || c.held.weight() + bound_bytes <= share());
  const CutCount k = sure ? CutCount{n, bound, bound, bound, unit}
                          : count_cut(c, dsid, entries, n, anc_scratch_);
  if (k.distinct * unit > capacity_) {
    // In this dataset's blocks: what the client can act on.
    const uint32_t slots = static_cast<uint32_t>(
        uint64_t{segment_.chunk_count()} * segment_.plan().chunk_bytes / unit);
    send_error(c, req,
               Status::ResourceExhausted(
                   "a cut of " + std::to_string(k.cut) + " blocks (" +
                   std::to_string(k.distinct) + " with the parents its rebuilds need) does " +
                   "not fit the cache: leases may hold " + std::to_string(capacity_ / unit) +
                   " of its " + std::to_string(slots) + " slots (the rest is " +
                   "kept for the rebuilds in flight); acquire it in batches of at most " +
                   std::to_string(share() / unit) + " blocks, or raise --mem"));
    return true;
  }
  if (c.held.weight() + k.new_to_connection * unit > capacity_) {
    // Not refused: it waits until this connection's other leases are released (a viewer
    // keeps its last cuts as stand-ins until the new one is complete).
    spdlog::warn("connection {} (pid {}): its leases hold {} blocks ({} bytes); a cut of {} "
                 "more waits until they are released (leases may hold {} bytes)",
                 c.id, c.pid, c.held.size(), c.held.weight(), k.new_to_connection, capacity_);
  }
  if (c.leases.size() >= wire::kMaxLeasesPerConnection) {
    send_error(c, req, Status::ResourceExhausted("too many open leases on this connection"));
    return true;
  }
  if (uint64_t{c.pins} + c.pending + c.waiting_blocks + n > wire::kMaxPinsPerConnection) {
    send_error(c, req, Status::ResourceExhausted("too many pinned blocks on this connection"));
    return true;
  }
  const uint32_t lease_id = c.next_lease++;
  Lease& lease = c.leases[lease_id];
  lease.dataset = dsid;
  lease.cut.resize(n);
  if (n) std::memcpy(lease.cut.data(), entries, size_t{n} * sizeof(wire::CutEntry));

  // Admitted now only if nobody waits before it (FIFO) and it fits; otherwise it waits
  // with its whole cut pending, and its blocks come as kReady once it is admitted.
  if (!sure && (!waitq_.empty() || admissible(c, k, false) != Admit::kYes)) {
    lease.waiting = true;
    ++c.waiting;
    c.waiting_blocks += n;
    waitq_.emplace_back(c.id, lease_id);
    ++waited_total_;
    admit_dirty_ = true;
    spdlog::debug("connection {} (pid {}): lease {} of {} blocks waits (held {}, all {} of {})",
                  c.id, c.pid, lease_id, n, c.held.size(), held_all_.size(), capacity_);
    wire::Writer w(&c.out);
    w.begin(wire::MessageType::kAcquireReply, req);
    w.u32(lease_id);
    w.u32(n);  // pending: every block
    w.u32(0);  // none ready
    w.end();
    return true;
  }
  lease.ancestors = anc_scratch_;
  admit(c, lease_id, lease, /*deferred=*/false);

  wire::Writer w(&c.out);
  w.begin(wire::MessageType::kAcquireReply, req);
  w.u32(lease_id);
  w.u32(lease.pending);
  uint32_t ready = 0;
  const size_t count_at = c.out.size();
  w.u32(0);  // ready count, patched below
  for (uint32_t i = 0; i < n; ++i) {
    if (lease.slots[i] == kNoSlot) continue;
    wire::SlotRef ref{i, lease.slots[i]};
    w.raw(&ref, sizeof(ref));
    ++ready;
  }
  std::memcpy(c.out.data() + count_at, &ready, 4);
  w.end();
  return true;
}

// ---- capacity ------------------------------------------------------------------------

void Server::cut_ancestors(const Dataset& ds, const wire::CutEntry* e, uint32_t n,
                           std::vector<uint64_t>* out) const {
  const SlotTable& t = cache_.slots();
  const Layout& layout = ds.store->layout();
  auto resident = [&](NodeId node) {
    const uint32_t s = t.find(BlockKey{ds.id, node});
    return s != kNoSlot && t.slot(s).state == SlotState::kReady;
  };
  out->clear();
  const auto* bytes = reinterpret_cast<const uint8_t*>(e);
  for (uint32_t i = 0; i < n; ++i) {
    uint64_t raw;
    std::memcpy(&raw, bytes + i * sizeof(*e), 8);
    NodeId node(raw);
    if (resident(node)) continue;  // pinned as it is admitted: no rebuild
    // A rebuild pins its parent; a parent not resident is rebuilt first, from its own.
    while (node.level() > 0) {
      node = layout.parent(node);
      out->push_back(node.raw());
      if (resident(node)) break;
    }
  }
  std::sort(out->begin(), out->end());
  out->erase(std::unique(out->begin(), out->end()), out->end());
}

Server::CutCount Server::count_cut(const Connection& c, uint32_t dsid, const wire::CutEntry* e,
                                   uint32_t n, const std::vector<uint64_t>& ancestors) {
  // A cut may name a block twice, or a block and its parent; each holds one slot.
  cut_scratch_.resize(n);
  const auto* bytes = reinterpret_cast<const uint8_t*>(e);
  for (uint32_t i = 0; i < n; ++i) std::memcpy(&cut_scratch_[i], bytes + i * sizeof(*e), 8);
  std::sort(cut_scratch_.begin(), cut_scratch_.end());
  cut_scratch_.erase(std::unique(cut_scratch_.begin(), cut_scratch_.end()), cut_scratch_.end());
  CutCount k;
  k.cost = cost(dsid);
  k.cut = static_cast<uint32_t>(cut_scratch_.size());
  cut_scratch_.insert(cut_scratch_.end(), ancestors.begin(), ancestors.end());
  std::inplace_merge(cut_scratch_.begin(), cut_scratch_.begin() + k.cut, cut_scratch_.end());
  cut_scratch_.erase(std::unique(cut_scratch_.begin(), cut_scratch_.end()), cut_scratch_.end());
  k.distinct = static_cast<uint32_t>(cut_scratch_.size());
  for (uint64_t node : cut_scratch_) {
    const BlockKey key{dsid, NodeId(node)};
    if (c.held.contains(key)) continue;
    ++k.new_to_connection;
    if (!held_all_.contains(key)) ++k.new_to_all;
  }
  return k;
}

uint64_t Server::share() const {
  // Among the connections that hold or wait for blocks; at least an eighth of the
  // capacity each (and 16 chunks, 16 of the largest blocks, where the cache is that small).
  uint32_t active = 0;
  for (const auto& [id, c] : conns_) {
    if (!c->held.empty() || c->waiting > 0) ++active;
  }
  const uint64_t floor =
      std::max(capacity_ / 8, std::min<uint64_t>(capacity_, 16 * segment_.plan().chunk_bytes));
  return std::max(floor, capacity_ / std::max<uint32_t>(active, 1));
}

uint64_t Server::cost(uint32_t dataset) const {
  return segment_.plan().cost(catalogue_.get(dataset)->slot_class);
}

Server::Admit Server::admissible(const Connection& c, const CutCount& k,
                                 bool others_waiting) const {
  if (held_all_.weight() + k.new_to_all * k.cost > capacity_) return Admit::kNoRoom;
  // Within its share; or over it but holding nothing else (a cut larger than a share goes
  // once the connection's other leases are released); or nobody else is waiting.
  if (c.held.weight() + k.new_to_connection * k.cost <= share() || c.held.empty() ||
      !others_waiting) {
    return Admit::kYes;
  }
  return Admit::kOverShare;
}

void Server::hold(Connection& c, const BlockKey& k) {
  const uint64_t w = cost(k.dataset);
  if (c.held.increment(k, w) == 1) held_all_.increment(k, w);
}

void Server::unhold(Connection& c, const BlockKey& k) {
  const uint64_t w = cost(k.dataset);
  if (c.held.decrement(k, w) == 0) (void)held_all_.decrement(k, w);
}

void Server::admit(Connection& c, uint32_t lease_id, Lease& lease, bool deferred) {
  const Dataset* ds = catalogue_.get(lease.dataset);
  const uint32_t n = static_cast<uint32_t>(lease.cut.size());
  lease.waiting = false;
  lease.slots.assign(n, kNoSlot);
  lease.jobs.assign(n, JobRef{});
  lease.pending = 0;
  for (uint64_t a : lease.ancestors) hold(c, BlockKey{ds->id, NodeId(a)});
  for (uint32_t i = 0; i < n; ++i) {
    const wire::CutEntry e = lease.cut[i];
    hold(c, BlockKey{ds->id, NodeId(e.node)});
    JobRef job;
    uint32_t slot = cache_.acquire(*ds, NodeId(e.node), e.priority, Waiter{c.id, lease_id, i},
                                   &job);
    if (slot != kNoSlot) {
      lease.slots[i] = slot;
      ++c.pins;
      if (deferred) c.ready[lease_id].push_back(wire::ReadyEntry{i, slot, 0});
    } else {
      lease.jobs[i] = job;
      ++lease.pending;
      ++c.pending;
    }
  }
  if (deferred) {
    dirty_.insert(c.id);
    spdlog::debug("connection {} (pid {}): lease {} of {} blocks admitted ({} pending; "
                  "held {}, all {} of {})", c.id, c.pid, lease_id, n, lease.pending,
                  c.held.size(), held_all_.size(), capacity_);
  }
}

// A waiting cut's count includes the parents its rebuilds would pin (cut_ancestors). Blocks
// that become resident without a release (the prefetch; the jobs of released leases) can
// shorten those chains, and the cut may fit now. Without a recount it would wait for the
// next release, which never comes while the holders' viewers sit still. A pass costs about
// 0.1 ms for a 1000-block cut, so it runs at most every kRecountPeriod.
constexpr auto kRecountPeriod = std::chrono::milliseconds(5);

bool Server::recount_pending(std::chrono::steady_clock::time_point* at) const {
  if (waitq_.empty() || cache_.made_resident() == counted_resident_) return false;
  *at = counted_at_ + kRecountPeriod;
  return true;
}

void Server::admit_waiting() {
  admit_dirty_ = false;
  counted_at_ = std::chrono::steady_clock::now();
  counted_resident_ = cache_.made_resident();
  using Entry = std::pair<uint64_t, uint32_t>;
  for (bool progress = true; progress && !waitq_.empty();) {
    progress = false;
    std::unordered_set<uint64_t> passed;  // connections with a request left waiting this round
    std::deque<Entry> keep;
    // When nothing goes in order: the first request over its share that fits, else the
    // first request behind one that does not fit whose connection holds leases (it may be
    // what that connection waits for before it releases them: a viewer keeps its last cuts
    // until the new one is complete).
    std::optional<Entry> over_share, holder;
    bool blocked = false;
    for (const Entry& e : waitq_) {
      auto ct = conns_.find(e.first);
      if (ct == conns_.end() || ct->second->closing) continue;
      Connection& c = *ct->second;
      auto lt = c.leases.find(e.second);
      if (lt == c.leases.end() || !lt->second.waiting) continue;  // released meanwhile
      if (passed.count(e.first)) {  // its connection's requests go in order
        keep.push_back(e);
        continue;
      }
      Lease& lease = lt->second;
      const uint32_t n = static_cast<uint32_t>(lease.cut.size());
      cut_ancestors(*catalogue_.get(lease.dataset), lease.cut.data(), n, &anc_scratch_);
      const CutCount k = count_cut(c, lease.dataset, lease.cut.data(), n, anc_scratch_);
      if (!blocked) {
        bool others = false;
        for (const auto& [oid, o] : conns_) {
          if (oid != e.first && o->waiting > 0) others = true;
        }
        const Admit a = admissible(c, k, others);
        if (a == Admit::kYes) {
          --c.waiting;
          c.waiting_blocks -= n;
          lease.ancestors = anc_scratch_;
          admit(c, e.second, lease, /*deferred=*/true);
          progress = true;
          continue;
        }
        // One that does not fit stops those behind it, so that it is not starved by
        // smaller ones; one over its share waits for its connection's releases.
        if (a == Admit::kNoRoom) blocked = true;
        else if (!over_share) over_share = e;
      } else if (!holder && !c.held.empty() &&
                 held_all_.weight() + k.new_to_all * k.cost <= capacity_) {
        holder = e;
      }
      passed.insert(e.first);
      keep.push_back(e);
    }
    waitq_ = std::move(keep);
    if (progress) continue;
    const std::optional<Entry> go = over_share ? over_share : holder;
    if (!go) break;
    Connection& c = *conns_.at(go->first);
    Lease& lease = c.leases.at(go->second);
    const uint32_t n = static_cast<uint32_t>(lease.cut.size());
    --c.waiting;
    c.waiting_blocks -= n;
    cut_ancestors(*catalogue_.get(lease.dataset), lease.cut.data(), n, &lease.ancestors);
    admit(c, go->second, lease, /*deferred=*/true);
    std::erase(waitq_, *go);
    progress = true;
  }
}

void Server::publish_capacity() {
  const uint64_t s = share();
  if (s == published_share_) return;
  published_share_ = s;
  segment_.set_capacity(capacity_, s);
}

bool Server::on_block(const Waiter& wt, uint32_t slot, const Status& status) {
  auto it = conns_.find(wt.conn);
  if (it == conns_.end() || it->second->closing) return false;
  Connection& c = *it->second;
  auto lt = c.leases.find(wt.lease);
  if (lt == c.leases.end()) return false;
  Lease& lease = lt->second;
  if (wt.index >= lease.slots.size() || lease.slots[wt.index] != kNoSlot ||
      !lease.jobs[wt.index].valid()) {
    return false;
  }
  lease.jobs[wt.index] = JobRef{};
  --lease.pending;
  --c.pending;
  wire::ReadyEntry e{wt.index, kNoSlot, static_cast<uint32_t>(status.code())};
  if (status.ok()) {
    lease.slots[wt.index] = slot;
    ++c.pins;
    e.slot = slot;
  } else {
    unhold(c, BlockKey{lease.dataset, NodeId(lease.cut[wt.index].node)});  // never comes
    admit_dirty_ = true;
  }
  c.ready[wt.lease].push_back(e);
  dirty_.insert(c.id);
  return status.ok();
}

void Server::release_lease(Connection& c, uint32_t lease_id) {
  auto it = c.leases.find(lease_id);
  if (it == c.leases.end()) return;
  Lease& lease = it->second;
  admit_dirty_ = true;  // room, or a smaller share
  if (lease.waiting) {
    --c.waiting;
    c.waiting_blocks -= static_cast<uint32_t>(lease.cut.size());
    std::erase(waitq_, std::make_pair(c.id, lease_id));
  }
  if (!lease.waiting) {
    for (uint64_t a : lease.ancestors) unhold(c, BlockKey{lease.dataset, NodeId(a)});
  }
  for (size_t i = 0; i < lease.slots.size(); ++i) {
    const BlockKey key{lease.dataset, NodeId(lease.cut[i].node)};
    if (lease.slots[i] != kNoSlot) {
      cache_.unpin(lease.slots[i]);
      --c.pins;
      unhold(c, key);
    } else if (lease.jobs[i].valid()) {
      cache_.forget(lease.jobs[i]);
      --c.pending;
      unhold(c, key);
    }
  }
  c.leases.erase(it);
  c.ready.erase(lease_id);
}

void Server::flush_ready() {
  for (uint64_t id : dirty_) {
    auto it = conns_.find(id);
    if (it == conns_.end() || it->second->closing) continue;
    Connection& c = *it->second;
    wire::Writer w(&c.out);
    for (auto& [lease, entries] : c.ready) {
      for (size_t at = 0; at < entries.size(); at += wire::kMaxCutBlocks) {
        uint32_t k = static_cast<uint32_t>(std::min<size_t>(wire::kMaxCutBlocks, entries.size() - at));
        w.begin(wire::MessageType::kReady, 0);
        w.u32(lease);
        w.u32(k);
        w.raw(entries.data() + at, k * sizeof(wire::ReadyEntry));
        w.end();
      }
    }
    c.ready.clear();
    try_write(c);
  }
  dirty_.clear();
}

void Server::try_write(Connection& c) {
  while (c.out_sent < c.out.size()) {
    ssize_t s = ::send(c.fd, c.out.data() + c.out_sent, c.out.size() - c.out_sent,
                       MSG_NOSIGNAL | MSG_DONTWAIT);
    if (s < 0) {
      if (errno == EINTR) continue;
      if (errno == EAGAIN || errno == EWOULDBLOCK) break;
      c.closing = true;
      c.peer_gone = true;
      return;
    }
    c.out_sent += static_cast<size_t>(s);
  }
  if (c.out_sent == c.out.size()) {
    c.out.clear();
    c.out_sent = 0;
    // A burst's buffer is not kept: idle connections hold no memory.
    if (c.out.capacity() > kReadChunk) std::vector<uint8_t>().swap(c.out);
  } else if (c.out_sent > (1u << 20)) {
    c.out.erase(c.out.begin(), c.out.begin() + static_cast<ptrdiff_t>(c.out_sent));
    c.out_sent = 0;
  }
  account(c);
  bool want = !c.out.empty();
  const size_t q = queued(c.out, c.out_sent);
  bool resume = c.reading_paused && !c.draining && q <= wire::kMaxOutputBytes / 2 &&
                (!c.paused_global || q == 0 || out_total_ <= opt_.max_output_total_bytes);
  if (resume) c.paused_global = false;
  if (want != c.want_write || resume) {
    c.want_write = want;
    if (resume) c.reading_paused = false;
    update_events(c);  // frames that waited in the input buffer: run() picks them up
  }
}

void Server::update_events(Connection& c) {
  epoll_event ev{};
  ev.events = EPOLLRDHUP | (c.reading_paused ? 0u : uint32_t{EPOLLIN}) |
              (c.want_write ? uint32_t{EPOLLOUT} : 0u);
  ev.data.u64 = c.id;
  if (::epoll_ctl(epoll_fd_, EPOLL_CTL_MOD, c.fd, &ev) != 0) {
    // Its events cannot be changed (ENOMEM): the connection could stall or spin; close it.
    spdlog::warn("connection {} (pid {}): epoll_ctl: {}; closing it", c.id, c.pid,
                 std::strerror(errno));
    c.closing = true;
  }
}

void Server::account(Connection& c) {
  const size_t q = queued(c.out, c.out_sent);
  out_total_ = out_total_ - c.accounted + q;
  c.accounted = q;
}

bool Server::output_over(const Connection& c) const {
  const size_t q = queued(c.out, c.out_sent);
  return q > wire::kMaxOutputBytes || (q > 0 && out_total_ > opt_.max_output_total_bytes);
}

void Server::resume_global_pauses() {
  if (!global_paused_ || out_total_ > opt_.max_output_total_bytes) return;
  global_paused_ = false;
  for (auto& [id, c] : conns_) {
    if (!c->paused_global) continue;
    c->paused_global = false;
    if (c->closing || c->draining || queued(c->out, c->out_sent) > wire::kMaxOutputBytes / 2) continue;
    c->reading_paused = false;  // its waiting input is picked up by the next round
    update_events(*c);
  }
}

void Server::close_connection(uint64_t id, bool force) {
  auto it = conns_.find(id);
  if (it == conns_.end()) return;
  Connection& c = *it->second;
  const auto now = std::chrono::steady_clock::now();
  if (!c.draining) {
    std::vector<uint32_t> leases;
    for (auto& [l, _] : c.leases) leases.push_back(l);
    for (uint32_t l : leases) release_lease(c, l);
    board_.forget(c.id);
    c.ready.clear();
    dirty_.erase(id);
    if (!force && !c.peer_gone && c.out_sent < c.out.size()) {
      // Output still queued (an error frame behind replies the client did not read): the
      // pins go now, the bytes get up to kDrainMs to leave.
      c.draining = true;
      c.drain_until = now + std::chrono::milliseconds(kDrainMs);
      c.reading_paused = true;
      c.want_write = true;
      update_events(c);
      try_write(c);
      if (c.out_sent < c.out.size() && !c.peer_gone) return;
    }
  } else if (!force && !c.peer_gone && c.out_sent < c.out.size() && now < c.drain_until) {
    return;  // still draining
  }
  // Whatever is left gets one last non-blocking write before the close.
  if (!c.peer_gone && c.out_sent < c.out.size()) {
    ssize_t s = ::send(c.fd, c.out.data() + c.out_sent, c.out.size() - c.out_sent,
                       MSG_NOSIGNAL | MSG_DONTWAIT);
    (void)s;  // best effort: the connection is going either way
  }
  out_total_ -= c.accounted;
  if (epoll_fd_ >= 0) ::epoll_ctl(epoll_fd_, EPOLL_CTL_DEL, c.fd, nullptr);
  ::close(c.fd);
  spdlog::debug("connection {} (pid {}) closed", c.id, c.pid);
  dirty_.erase(id);
  conns_.erase(it);
}

// ---- stats ---------------------------------------------------------------------------

std::vector<uint64_t> Server::stats_values() const {
  const CacheStats& s = cache_.stats();
  const SlotTable& t = cache_.slots();
  uint64_t clients = 0, leases = 0, waiting_requests = 0, waiting_blocks = 0;
  for (const auto& [id, c] : conns_) {
    if (c->hello && !c->draining) ++clients;
    leases += c->leases.size();
    waiting_requests += c->waiting;
    waiting_blocks += c->waiting_blocks;
  }
  std::vector<uint64_t> v = {
      t.ready_slots(),
      t.pinned_slots(),
      s.ram_hits,
      s.disk_hits,
      s.misses,
      t.evictions(),
      s.spilled,
      clients,
      uint64_t{t.chunk_count()} * t.plan().per_chunk.back(),
      t.free_slots(),
      disk_ ? disk_->valid_count() : 0u,
      disk_ ? disk_->slot_count() : 0u,
      disk_ ? disk_->evictions() : 0u,
      disk_ ? disk_->corrupt_reads() : 0u,
      disk_ ? disk_->read_errors() + disk_->write_errors() : 0u,
      disk_ && disk_->writable() ? 1u : 0u,
      s.coalesced,
      cache_.queued_jobs(),
      cache_.running_jobs(),
      s.reconstructed,
      s.reconstruct_bytes,
      s.reconstruct_ns,
      s.prefetched,
      s.cancelled,
      s.failed,
      refused_,
      protocol_errors_,
      leases,
      catalogue_.size(),
      static_cast<uint64_t>(std::max<int64_t>(unix_seconds() - started_, 0)),
      visibility_updates_,
      waiting_requests,
      waiting_blocks,
      held_all_.size(),
      capacity_ / segment_.plan().chunk_bytes,
      share() / segment_.plan().chunk_bytes,
      waited_total_,
      held_all_.weight(),
      capacity_,
      share(),
      t.plan().classes(),
  };
  for (uint32_t k = 0; k < wire::kMaxSlotClasses; ++k) {
    const bool has = k < t.plan().classes();
    v.push_back(has ? t.plan().strides[k] : 0);
    v.push_back(has ? t.class_slots(k) : 0);
    v.push_back(has ? t.class_used(k) : 0);
  }
  static_assert(wire::kStatCount == 37 + 4 + 3 * wire::kMaxSlotClasses);
  return v;
}

}  // namespace voltree::daemon
