#include "client/client.h"

#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>

#include "storage/secure_dir.h"

namespace voltree::client {

namespace {
constexpr size_t kReadChunk = 64 * 1024;

Status lost(const std::string& why) { return Status::Unavailable("daemon connection: " + why); }

// The uid of the process that listens on the socket, if it is ours, root's, or that of the
// owner of a socket directory the user named (a shared daemon): anyone else could be a
// fake daemon naming a forged segment.
Result<uid_t> trusted_peer(int fd, const std::string& socket_path, uid_t dir_owner) {
  ucred cred{};
  socklen_t len = sizeof(cred);
  if (::getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &cred, &len) != 0) {
    return Status::IoError("SO_PEERCRED on " + socket_path + ": " + std::strerror(errno));
  }
  if (!trusted_uid(cred.uid) && cred.uid != dir_owner) {
    return Status::IoError("the process serving " + socket_path + " (pid " +
                           std::to_string(cred.pid) + ") runs as uid " +
                           std::to_string(cred.uid) + ", not as you (uid " +
                           std::to_string(::geteuid()) +
                           ") or root (nor as the owner of a socket directory shared with "
                           "your group); refusing to trust it: stop it, or use a socket in a "
                           "directory that only you can change (--socket or $VOLTREE_SOCKET)");
  }
  return cred.uid;
}
}  // namespace

Result<std::shared_ptr<Client>> Client::Connect(const std::string& socket_path,
                                                std::chrono::milliseconds timeout) {
  std::shared_ptr<Client> c(new Client());
  c->socket_path_ = socket_path.empty() ? wire::default_socket_path() : socket_path;
  sockaddr_un addr{};
  addr.sun_family = AF_UNIX;
  if (c->socket_path_.size() >= sizeof(addr.sun_path)) {
    return Status::InvalidArgument("socket path too long: " + c->socket_path_);
  }
  std::memcpy(addr.sun_path, c->socket_path_.c_str(), c->socket_path_.size() + 1);
  // The default socket must be in a directory of our own; a socket the user named may be
  // another user's shared daemon (--group), trusted when it runs as the directory's owner.
  uid_t dir_owner = ::geteuid();
  if (socket_path.empty()) {
    RETURN_IF_ERROR(check_socket_dir(c->socket_path_));
  } else {
    RETURN_IF_ERROR(check_shared_socket_dir(c->socket_path_, &dir_owner));
  }
  c->fd_ = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (c->fd_ < 0) return Status::IoError(std::string("socket: ") + std::strerror(errno));
  if (::connect(c->fd_, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0) {
    return Status::Unavailable("no voltreed at " + c->socket_path_ + ": " +
                               std::strerror(errno));
  }
  ASSIGN_OR_RETURN(const uid_t daemon_uid, trusted_peer(c->fd_, c->socket_path_, dir_owner));
  std::lock_guard<std::mutex> l(c->mu_);
  std::vector<uint8_t> msg;
  wire::Writer w(&msg);
  const uint32_t req = c->next_request_++;
  wire::encode(w, req, wire::Hello{});
  Status sent = c->send_locked(msg);
  std::vector<uint8_t> payload;
  // A daemon that refuses us says why before it closes; read that even if the send failed.
  Status got = c->await_reply_locked(req, wire::MessageType::kHelloReply, &payload,
                                     Clock::now() + (sent.ok() ? timeout : std::chrono::milliseconds(500)));
  if (!got.ok()) return got;
  RETURN_IF_ERROR(sent);
  wire::Reader r(payload.data(), payload.size());
  wire::HelloReply rep;
  if (!wire::decode(r, &rep)) return Status::Corruption("malformed hello reply from voltreed");
  if (rep.version != wire::kProtocolVersion) {
    return Status::Unsupported("voltreed speaks protocol " + std::to_string(rep.version));
  }
  c->daemon_pid_ = rep.daemon_pid;
  ASSIGN_OR_RETURN(c->segment_, SegmentView::Attach(rep.segment_name, rep.segment_bytes, daemon_uid));
  return c;
}

Client::~Client() {
  if (fd_ >= 0) ::close(fd_);
}

Status Client::send_locked(const std::vector<uint8_t>& bytes) {
  if (broken_) return lost("closed earlier");
  size_t off = 0;
  while (off < bytes.size()) {
    ssize_t s = ::send(fd_, bytes.data() + off, bytes.size() - off, MSG_NOSIGNAL);
    if (s < 0) {
      if (errno == EINTR) continue;
      broken_ = true;
      return lost(std::strerror(errno));
    }
    off += static_cast<size_t>(s);
  }
  return Status::Ok();
}

Status Client::read_frame_locked(Clock::time_point deadline, wire::FrameHeader* h,
                                 std::vector<uint8_t>* payload) {
  for (;;) {
    if (in_used_ >= wire::kFrameHeaderBytes) {
      if (!wire::parse_frame_header(in_.data(), h)) {
        broken_ = true;
        return Status::Corruption("malformed frame from voltreed");
      }
      const size_t total = wire::kFrameHeaderBytes + h->length;
      if (in_used_ >= total) {
        payload->assign(in_.begin() + wire::kFrameHeaderBytes, in_.begin() + total);
        std::memmove(in_.data(), in_.data() + total, in_used_ - total);
        in_used_ -= total;
        return Status::Ok();
      }
    }
    if (eof_) return lost("closed");
    auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
    if (left.count() < 0) return Status::Unavailable("timed out waiting for voltreed");
    pollfd p{fd_, POLLIN, 0};
    int n = ::poll(&p, 1, static_cast<int>(std::min<int64_t>(left.count(), 1 << 30)));
    if (n < 0 && errno == EINTR) continue;
    if (n == 0) return Status::Unavailable("timed out waiting for voltreed");
    if (in_.size() < in_used_ + kReadChunk) in_.resize(in_used_ + kReadChunk);
    ssize_t r = ::recv(fd_, in_.data() + in_used_, in_.size() - in_used_, MSG_DONTWAIT);
    if (r == 0) {
      broken_ = eof_ = true;
      continue;  // deliver what is buffered, then report the loss
    }
    if (r < 0) {
      if (errno == EAGAIN || errno == EINTR) continue;
      broken_ = eof_ = true;
      return lost(std::strerror(errno));
    }
    in_used_ += static_cast<size_t>(r);
  }
}

Status Client::file_ready_locked(const std::vector<uint8_t>& payload) {
  wire::Reader r(payload.data(), payload.size());
  uint32_t lease;
  std::vector<wire::ReadyEntry> entries;
  if (!wire::decode_ready(r, &lease, &entries)) {
    broken_ = true;
    return Status::Corruption("malformed ready notification from voltreed");
  }
  if (!leases_.count(lease)) return Status::Ok();  // released meanwhile
  for (const auto& e : entries) {
    if (e.status == 0 && e.slot >= segment_->slot_count()) {
      broken_ = true;
      return Status::Corruption("voltreed named slot " + std::to_string(e.slot));
    }
  }
  auto& v = ready_[lease];
  v.insert(v.end(), entries.begin(), entries.end());
  return Status::Ok();
}

Status Client::await_reply_locked(uint32_t request, wire::MessageType type,
                                  std::vector<uint8_t>* payload, Clock::time_point deadline) {
  for (;;) {
    wire::FrameHeader h;
    if (Status s = read_frame_locked(deadline, &h, payload); !s.ok()) {
      if (!broken_) {
        // No reply in time: the daemon may still send it (an acquire's, whose lease this
        // client would never learn of and so never release), and the replies after it
        // would be read as this one's. Done with the connection: closing it makes the
        // daemon drop its leases, and a ReconnectingSource connects again.
        broken_ = true;
        ::shutdown(fd_, SHUT_RDWR);
        return lost("timed out waiting for voltreed's reply; connection dropped (its leases "
                    "are released)");
      }
      return s;
    }
    auto t = static_cast<wire::MessageType>(h.type);
    if (t == wire::MessageType::kReady) {
      RETURN_IF_ERROR(file_ready_locked(*payload));
      continue;
    }
    if (t == wire::MessageType::kError) {
      wire::Reader r(payload->data(), payload->size());
      uint32_t code;
      std::string msg;
      if (!wire::decode_error(r, &code, &msg) || code > 8) {
        broken_ = true;
        return Status::Corruption("malformed error reply from voltreed");
      }
      if (h.request != request && h.request != 0) continue;
      if (h.request == 0) broken_ = true;  // the daemon closes after an unsolicited error
      switch (static_cast<Status::Code>(code)) {
        case Status::Code::kNotFound: return Status::NotFound(msg);
        case Status::Code::kInvalidArgument: return Status::InvalidArgument(msg);
        case Status::Code::kResourceExhausted: return Status::ResourceExhausted(msg);
        case Status::Code::kUnsupported: return Status::Unsupported(msg);
        case Status::Code::kCorruption: return Status::Corruption(msg);
        case Status::Code::kIoError: return Status::IoError(msg);
        case Status::Code::kInternal: return Status::Internal(msg);
        default: return Status::Unavailable(msg);
      }
    }
    if (h.request == request && t == type) return Status::Ok();
    broken_ = true;
    return Status::Corruption("unexpected message type " + std::to_string(h.type) +
                              " from voltreed");
  }
}

Result<DatasetInfo> Client::open(const std::string& store_path) {
  // The daemon resolves paths in its own working directory: send an absolute one.
  std::string path = store_path;
  if (char* real = ::realpath(store_path.c_str(), nullptr)) {
    path = real;
    std::free(real);
  }
  std::lock_guard<std::mutex> l(mu_);
  out_.clear();
  wire::Writer w(&out_);
  const uint32_t req = next_request_++;
  wire::encode(w, req, wire::Open{path});
  RETURN_IF_ERROR(send_locked(out_));
  std::vector<uint8_t> payload;
  RETURN_IF_ERROR(await_reply_locked(req, wire::MessageType::kOpenReply, &payload,
                                     Clock::now() + reply_timeout_));
  wire::Reader r(payload.data(), payload.size());
  wire::OpenReply rep;
  if (!wire::decode(r, &rep)) return Status::Corruption("malformed open reply from voltreed");
  if (wire::slot_class_for(segment_->header(), rep.block_bytes) >= segment_->header().class_count) {
    return Status::Corruption("voltreed's blocks do not fit its slots");
  }
  DatasetInfo d;
  d.id = rep.dataset;
  d.fingerprint = rep.fingerprint;
  d.path = store_path;
  d.dims = rep.dims;
  d.block = rep.block;
  d.dtype = rep.dtype;
  d.levels = static_cast<int>(rep.levels);
  d.block_bytes = rep.block_bytes;
  return d;
}

Result<Client::Acquired> Client::acquire(uint32_t dataset, const wire::CutEntry* cut,
                                         uint32_t count) {
  Acquired a;
  RETURN_IF_ERROR(acquire(dataset, cut, count, &a));
  return a;
}

Status Client::acquire(uint32_t dataset, const wire::CutEntry* cut, uint32_t count,
                       Acquired* a) {
  if (count > wire::kMaxCutBlocks) {
    return Status::ResourceExhausted("a cut of " + std::to_string(count) +
                                     " blocks is over the protocol's bound of " +
                                     std::to_string(wire::kMaxCutBlocks));
  }
  std::lock_guard<std::mutex> l(mu_);
  out_.clear();
  wire::Writer w(&out_);
  const uint32_t req = next_request_++;
  wire::encode_acquire(w, req, dataset, cut, count);
  RETURN_IF_ERROR(send_locked(out_));
  RETURN_IF_ERROR(await_reply_locked(req, wire::MessageType::kAcquireReply, &reply_,
                                     Clock::now() + reply_timeout_));
  wire::Reader r(reply_.data(), reply_.size());
  uint32_t n = 0;
  const uint8_t* refs = nullptr;
  if (!r.u32(&a->lease) || !r.u32(&a->pending) || !r.u32(&n) || n > count ||
      !(refs = r.entries(n, sizeof(wire::SlotRef)))) {
    broken_ = true;
    return Status::Corruption("malformed acquire reply from voltreed");
  }
  a->ready.resize(n);
  // data() is null when nothing is ready (make test-asan: UBSan stops on memcpy from null).
  if (n) std::memcpy(a->ready.data(), refs, n * sizeof(wire::SlotRef));
  for (const auto& s : a->ready) {
    if (s.index >= count || s.slot >= segment_->slot_count()) {
      broken_ = true;
      return Status::Corruption("voltreed's acquire reply names a bad index or slot");
    }
  }
  leases_.insert(a->lease);
  return Status::Ok();
}

Status Client::release(uint32_t lease) {
  std::lock_guard<std::mutex> l(mu_);
  if (!leases_.erase(lease)) return Status::InvalidArgument("unknown lease");
  ready_.erase(lease);
  out_.clear();
  wire::Writer w(&out_);
  wire::encode_release(w, 0, lease);
  return send_locked(out_);
}

Status Client::take_ready(uint32_t lease, std::vector<wire::ReadyEntry>* out,
                          std::chrono::milliseconds timeout) {
  const auto deadline = Clock::now() + timeout;
  for (;;) {
    std::unique_lock<std::mutex> l(mu_);
    // Take in whatever is already on the socket without blocking.
    for (;;) {
      pollfd p{fd_, POLLIN, 0};
      if (in_used_ < wire::kFrameHeaderBytes && (eof_ || ::poll(&p, 1, 0) <= 0)) break;
      wire::FrameHeader h;
      std::vector<uint8_t> payload;
      Status s = read_frame_locked(Clock::now() + std::chrono::milliseconds(5), &h, &payload);
      if (!s.ok()) {
        if (eof_ || broken_) return s;
        break;  // a partial frame: wait for the rest below
      }
      if (static_cast<wire::MessageType>(h.type) == wire::MessageType::kReady) {
        RETURN_IF_ERROR(file_ready_locked(payload));
      } else if (static_cast<wire::MessageType>(h.type) == wire::MessageType::kError) {
        broken_ = true;
        return Status::Unavailable("voltreed closed the connection (protocol error)");
      }
    }
    auto it = ready_.find(lease);
    if (it != ready_.end() && !it->second.empty()) {
      out->insert(out->end(), it->second.begin(), it->second.end());
      it->second.clear();
      return Status::Ok();
    }
    if (broken_) return lost("closed");
    auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
    if (left.count() <= 0) return Status::Ok();
    // Wait for more in short slices so that other threads get the mutex in between.
    pollfd p{fd_, POLLIN, 0};
    l.unlock();
    ::poll(&p, 1, static_cast<int>(std::min<int64_t>(left.count(), 20)));
  }
}

Status Client::publish_visibility(uint32_t dataset, const wire::VisibilityEntry* entries,
                                  uint32_t count) {
  if (count > wire::kMaxCutBlocks) {
    return Status::ResourceExhausted("too many visibility entries in one message");
  }
  std::lock_guard<std::mutex> l(mu_);
  out_.clear();
  wire::Writer w(&out_);
  wire::encode_visibility(w, 0, dataset, entries, count);
  return send_locked(out_);
}

Result<std::vector<std::pair<std::string, uint64_t>>> Client::stats() {
  std::lock_guard<std::mutex> l(mu_);
  out_.clear();
  wire::Writer w(&out_);
  const uint32_t req = next_request_++;
  wire::encode_stats_request(w, req);
  RETURN_IF_ERROR(send_locked(out_));
  std::vector<uint8_t> payload;
  RETURN_IF_ERROR(await_reply_locked(req, wire::MessageType::kStatsReply, &payload,
                                     Clock::now() + reply_timeout_));
  wire::Reader r(payload.data(), payload.size());
  std::vector<uint64_t> values;
  if (!wire::decode_stats_reply(r, &values)) {
    return Status::Corruption("malformed stats reply from voltreed");
  }
  std::vector<std::pair<std::string, uint64_t>> out;
  for (size_t i = 0; i < values.size() && i < wire::kStatCount; ++i) {
    out.emplace_back(wire::kStatNames[i], values[i]);
  }
  return out;
}

Status Client::send_raw_for_test(const std::vector<uint8_t>& bytes) {
  std::lock_guard<std::mutex> l(mu_);
  return send_locked(bytes);
}

Status Client::read_frame_for_test(uint16_t* type, std::vector<uint8_t>* payload,
                                   std::chrono::milliseconds timeout) {
  std::lock_guard<std::mutex> l(mu_);
  wire::FrameHeader h;
  RETURN_IF_ERROR(read_frame_locked(Clock::now() + timeout, &h, payload));
  *type = h.type;
  return Status::Ok();
}

}  // namespace voltree::client
