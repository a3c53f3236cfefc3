// Server: voltreed's request loop — one thread, epoll over the listening Unix socket, the
// connections, the workers' eventfd and a stop fd. It parses frames (client/protocol.h),
// checks every id, size and count against the catalogue and the bounds, turns requests
// into Cache calls, and routes ready blocks back to the leases that wait for them.
//
// Each connection owns its leases; a lease owns one pin per block handed out. Closing a
// connection — cleanly, by a crash of the client, or by the server after a malformed
// message — releases its leases, so a crashed viewer frees its pins. Nothing a client
// sends can throw out of the loop or touch another connection: a protocol error closes
// only the connection that made it.
//
// Access: SO_PEERCRED on every accepted connection; only the daemon's uid may talk to it,
// or members of the configured group with --group.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <cstdint>
#include <deque>
#include <memory>
#include <string>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "daemon/block_counts.h"
#include "daemon/cache.h"
#include "daemon/catalogue.h"
#include "daemon/visibility_board.h"

namespace voltree::daemon {

struct ServerOptions {
  std::string socket_path;
  bool group_access = false;  // members of `group` may connect too
  gid_t group = static_cast<gid_t>(-1);
  bool prefetch = true;        // visibility-board prefetch when idle
  int prefetch_idle_ms = 50;   // "idle": no event for this long and no job queued
  // A connection that has not sent hello this long after it was accepted is closed.
  int handshake_timeout_ms = 5000;
  // Connections one uid may hold (the total is client::wire::kMaxConnections).
  uint32_t max_connections_per_uid = 192;
  // Output queued for all connections together: above it, every connection with output
  // queued stops being read until the total is back under it.
  size_t max_output_total_bytes = size_t{64} << 20;
};

// True when a daemon answers on the socket at `path` (checked before the segment is made).
bool socket_in_use(const std::string& path);

class Server final : public CacheListener {
 public:
  // Everything passed must outlive the server.
  Server(ServerOptions options, Catalogue& catalogue, Segment& segment, DiskTier* disk,
         WorkerPool& workers, Cache::Options cache_options);
  ~Server() override;

  // Creates the socket (and its directory, mode 0700). Errors: Unavailable when another
  // daemon answers on the path; IoError.
  Status listen();
  // Serves until stop_fd becomes readable (a signalfd for SIGTERM/SIGINT) or request_stop().
  Status run(int stop_fd);
  // Thread-safe.
  void request_stop();

  // kStatNames order.
  std::vector<uint64_t> stats_values() const;

  bool on_block(const Waiter& w, uint32_t slot, const Status& status) override;

 private:
  struct Lease {
    uint32_t dataset = 0;
    std::vector<client::wire::CutEntry> cut;
    std::vector<uint32_t> slots;  // per cut entry: the pinned slot, or kNoSlot
    std::vector<JobRef> jobs;     // per cut entry: the job it waits for
    std::vector<uint64_t> ancestors;  // held too, for the rebuilds (cut_ancestors)
    uint32_t pending = 0;
    // Not admitted yet (in waitq_): it holds nothing; its whole cut is pending.
    bool waiting = false;
  };
  struct Connection {
    uint64_t id = 0;
    int fd = -1;
    pid_t pid = 0;
    uid_t uid = 0;
    bool hello = false;
    bool closing = false;
    bool reading_paused = false;
    bool paused_global = false;  // paused by max_output_total_bytes
    bool want_write = false;
    std::chrono::steady_clock::time_point accepted{};
    size_t accounted = 0;  // queued output counted in out_total_
    // Closed by the daemon with output still queued (an error frame behind unread
    // replies): its leases are gone, it is no longer read, and it is written to until the
    // output is out, the peer is gone, or drain_until passes.
    bool draining = false;
    bool peer_gone = false;
    std::chrono::steady_clock::time_point drain_until{};
    std::vector<uint8_t> in;
    std::vector<uint8_t> out;
    size_t out_sent = 0;
    std::unordered_set<uint32_t> opened;
    std::unordered_map<uint32_t, Lease> leases;
    uint32_t next_lease = 1;
    uint32_t pins = 0, pending = 0;
    // The distinct blocks its admitted leases hold (pinned, or pending a rebuild), each
    // with the number of its lease entries: what its share is counted in.
    BlockCounts held;
    uint32_t waiting = 0, waiting_blocks = 0;  // leases not admitted yet, and their entries
    std::unordered_map<uint32_t, std::vector<client::wire::ReadyEntry>> ready;
  };

  void accept_all();
  // The listening socket on EMFILE/ENFILE: one pending connection taken with the reserve
  // fd and closed; false when that failed too (the listener is then parked a moment).
  bool shed_one_connection(int err);
  void park_listener(std::chrono::milliseconds for_how_long);
  void refuse(int fd, const std::string& why);
  void close_idle_handshakes();
  void account(Connection& c);
  bool output_over(const Connection& c) const;
  void resume_global_pauses();
  bool has_request(const Connection& c) const;
  int loop_timeout(int timeout) const;
  bool peer_allowed(uid_t uid, gid_t gid) const;
  void on_readable(Connection& c);
  void process_input(Connection& c);
  // false: close the connection.
  bool handle(Connection& c, const client::wire::FrameHeader& h, const uint8_t* payload);
  bool handle_acquire(Connection& c, uint32_t req, client::wire::Reader& r);
  void release_lease(Connection& c, uint32_t lease);
  // ---- capacity (daemon/README.md, "Capacity") ----
  // The ancestors a cut's rebuilds will pin: the parent of every block that is not
  // resident, and on up while the parent is not resident either. Sorted and distinct.
  void cut_ancestors(const Dataset& ds, const client::wire::CutEntry* e, uint32_t n,
                     std::vector<uint64_t>* out) const;
  // Counts the distinct blocks of a cut and its ancestors, those the connection does not
  // hold yet, and those no admitted lease holds.
  // In blocks; cost: the bytes each of them counts for (its slot class's, one dataset).
  struct CutCount {
    uint32_t cut = 0, distinct = 0, new_to_connection = 0, new_to_all = 0;
    uint64_t cost = 1;
  };
  CutCount count_cut(const Connection& c, uint32_t dataset, const client::wire::CutEntry* e,
                     uint32_t n, const std::vector<uint64_t>& ancestors);
  // A connection's fair share of capacity_ now, in bytes.
  uint64_t share() const;
  // The bytes a block of the dataset counts for (its slot class's cost).
  uint64_t cost(uint32_t dataset) const;
  enum class Admit { kYes, kOverShare, kNoRoom };
  Admit admissible(const Connection& c, const CutCount& k, bool others_waiting) const;
  // Pins or queues the lease's blocks (it is admitted); deferred: resident blocks go out as
  // kReady entries (the acquire reply went out when the lease was queued).
  void admit(Connection& c, uint32_t lease_id, Lease& lease, bool deferred);
  // Admits waiting leases in FIFO order while they fit (after releases and closes, and
  // after blocks become resident: recount_pending).
  void admit_waiting();
  // Blocks have become resident since the waiting leases were counted: a cut's rebuilds may
  // now need fewer parents. `at`: when the recount is allowed (rate-limited).
  bool recount_pending(std::chrono::steady_clock::time_point* at) const;
  void hold(Connection& c, const BlockKey& k);
  void unhold(Connection& c, const BlockKey& k);
  void publish_capacity();
  void protocol_error(Connection& c, const std::string& why);
  void send_error(Connection& c, uint32_t req, const Status& s);
  void flush_ready();
  void try_write(Connection& c);
  void update_events(Connection& c);
  // force: now, without draining its queued output first (shutdown).
  void close_connection(uint64_t id, bool force = false);
  void maybe_prefetch();

  ServerOptions opt_;
  Catalogue& catalogue_;
  Segment& segment_;
  DiskTier* disk_;
  WorkerPool& workers_;
  Cache cache_;
  VisibilityBoard board_;
  int listen_fd_ = -1, epoll_fd_ = -1, wake_fd_ = -1;
  ino_t socket_inode_ = 0;
  std::unordered_map<uint64_t, std::unique_ptr<Connection>> conns_;
  std::unordered_set<uint64_t> dirty_;  // connections with ready entries to send
  uint64_t next_conn_ = 16;
  uint64_t prefetched_version_ = 0;
  std::chrono::steady_clock::time_point last_acquire_{};
  uint64_t refused_ = 0, protocol_errors_ = 0, visibility_updates_ = 0;
  int64_t started_ = 0;
  std::vector<uint8_t> scratch_;
  // fd exhaustion: a descriptor held on /dev/null, given up to accept and drop one
  // connection; the listener parked (not polled) until listen_parked_until_.
  int reserve_fd_ = -1;
  bool listen_parked_ = false;
  std::chrono::steady_clock::time_point listen_parked_until_{};
  std::chrono::steady_clock::time_point accept_log_at_{};
  uint64_t accept_errors_unlogged_ = 0;
  size_t out_total_ = 0;
  bool global_paused_ = false;
  // Capacity: admitted leases together hold at most capacity_ distinct blocks (the slots
  // less a reserve for the parents that rebuilds pin); waiting leases in arrival order.
  uint64_t capacity_ = 0;  // bytes (daemon/README.md, "Slot size classes")
  BlockCounts held_all_;  // block -> connections holding it
  std::deque<std::pair<uint64_t, uint32_t>> waitq_;  // (connection, lease)
  bool admit_dirty_ = false;
  // When the waiting leases were last counted, and how many blocks were resident by then
  // (admit_waiting also runs, at most every kRecountPeriod, when more have become resident).
  std::chrono::steady_clock::time_point counted_at_{};
  uint64_t counted_resident_ = 0;
  uint64_t published_share_ = 0;
  uint64_t waited_total_ = 0;
  std::vector<uint64_t> cut_scratch_, anc_scratch_;
};

}  // namespace voltree::daemon
