// Client: one connection to voltreed — hello, open a store, acquire and release cuts,
// collect ready notifications, publish visibility, read the counters — plus the
// read-only view of the daemon's segment that acquired slots point into.
//
// Most code wants the BlockSource on top of this (daemon_block_source.h, or
// connect_or_local() in block_source_factory.h); this class is the wire-level API that
// the source, `voltree warm`/`stat`, the tests and the benchmarks use.
//
// Thread-safety: every method may be called from any thread; calls are serialised on one
// mutex (one socket). Lifetime: slot pointers stay valid while the Client lives; a slot's
// contents are stable while the lease that named it is not released.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>
#include <unordered_set>
#include <utility>
#include <vector>

#include "client/protocol.h"
#include "client/segment_view.h"
#include "storage/layout.h"
#include "storage/status.h"
#include "storage/types.h"

namespace voltree::client {

struct DatasetInfo {
  uint32_t id = 0;
  uint64_t fingerprint = 0;
  std::string path;
  Dims3 dims, block;
  DataType dtype = DataType::kU8;
  int levels = 0;
  uint32_t block_bytes = 0;
};

class Client {
 public:
  // Connects and says hello. Errors: Unavailable (no daemon on the socket, refused, or
  // no answer within timeout), Unsupported (protocol version), IoError (the socket's
  // directory may be changed by another user, or the daemon runs as another user than us
  // or root: docs/SECURITY.md), and those of SegmentView::Attach. socket_path "" means wire::default_socket_path().
  static Result<std::shared_ptr<Client>> Connect(
      const std::string& socket_path = "",
      std::chrono::milliseconds timeout = std::chrono::milliseconds(5000));
  ~Client();
  Client(const Client&) = delete;
  Client& operator=(const Client&) = delete;

  // Errors: NotFound when the daemon does not serve the store.
  Result<DatasetInfo> open(const std::string& store_path);

  struct Acquired {
    uint32_t lease = 0;
    uint32_t pending = 0;               // blocks announced later through take_ready()
    std::vector<wire::SlotRef> ready;   // resident blocks: (index in the cut, slot)
  };
  // Sends a cut (ids must exist in the dataset; the daemon closes the connection
  // otherwise). Returns at once with the resident blocks. Errors: ResourceExhausted (cut
  // too large for the cache, or too many leases/pins), Unavailable (connection lost).
  Result<Acquired> acquire(uint32_t dataset, const wire::CutEntry* cut, uint32_t count);
  // The same, reusing out's buffers (no allocation per call once they have grown).
  Status acquire(uint32_t dataset, const wire::CutEntry* cut, uint32_t count, Acquired* out);
  // Releases a lease (no reply). Notifications for it that are in flight are dropped.
  Status release(uint32_t lease);
  // Appends the notifications received for `lease` to out. If there are none yet, waits
  // up to `timeout` for some (zero: does not wait). Ok with nothing appended on timeout.
  Status take_ready(uint32_t lease, std::vector<wire::ReadyEntry>* out,
                    std::chrono::milliseconds timeout);
  Status publish_visibility(uint32_t dataset, const wire::VisibilityEntry* entries,
                            uint32_t count);
  // The daemon's counters by name (wire::kStatNames).
  Result<std::vector<std::pair<std::string, uint64_t>>> stats();

  const SegmentView& segment() const { return *segment_; }
  // False once the connection broke: a send failed, the daemon closed it, a protocol
  // error, or a reply did not come in time. Every request fails from then on; a new Client is needed.
  bool connected() const {
    std::lock_guard<std::mutex> l(mu_);
    return !broken_;
  }
  uint32_t daemon_pid() const { return daemon_pid_; }
  // How long open, acquire and stats wait for their reply (default 30 s). A request whose
  // reply does not come in time drops the connection (connected() turns false): a late
  // reply would otherwise be read as the next request's, and the lease of a late acquire
  // reply never released.
  void set_reply_timeout(std::chrono::milliseconds t) {
    std::lock_guard<std::mutex> l(mu_);
    reply_timeout_ = t;
  }
  const std::string& socket_path() const { return socket_path_; }

  // Sends raw bytes as they are (tests of the daemon's checks), then reads one frame
  // back into *type/*payload, or fails with Unavailable when the daemon closes.
  Status send_raw_for_test(const std::vector<uint8_t>& bytes);
  Status read_frame_for_test(uint16_t* type, std::vector<uint8_t>* payload,
                             std::chrono::milliseconds timeout);

 private:
  Client() = default;
  using Clock = std::chrono::steady_clock;
  Status send_locked(const std::vector<uint8_t>& bytes);
  // Reads one frame (kReady frames are filed and not returned when file_ready).
  Status read_frame_locked(Clock::time_point deadline, wire::FrameHeader* h,
                           std::vector<uint8_t>* payload);
  // Reads until the reply to `request` arrives; kError replies become their Status.
  Status await_reply_locked(uint32_t request, wire::MessageType type,
                            std::vector<uint8_t>* payload, Clock::time_point deadline);
  Status file_ready_locked(const std::vector<uint8_t>& payload);

  mutable std::mutex mu_;
  int fd_ = -1;
  bool broken_ = false;  // no more requests (send failed, peer closed, or protocol error)
  bool eof_ = false;     // the daemon closed the socket
  std::string socket_path_;
  std::unique_ptr<SegmentView> segment_;
  uint32_t daemon_pid_ = 0;
  uint32_t next_request_ = 1;
  std::chrono::milliseconds reply_timeout_{30000};
  std::vector<uint8_t> in_;
  size_t in_used_ = 0;
  std::vector<uint8_t> out_;
  std::vector<uint8_t> reply_;  // the last reply's payload (reused)
  std::unordered_set<uint32_t> leases_;
  std::unordered_map<uint32_t, std::vector<wire::ReadyEntry>> ready_;
};

}  // namespace voltree::client
