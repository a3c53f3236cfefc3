// Daemon: voltreed assembled from its parts — catalogue, segment, disk tier, workers,
// server — in the order they depend on each other, and torn down in reverse on a clean
// shutdown (socket removed, disk tier flushed, segment unlinked). main.cc parses the
// command line into DaemonOptions; tests and benchmarks run the real binary.
#pragma once

#include <sys/types.h>

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "storage/status.h"

namespace voltree::daemon {

struct DaemonOptions {
  std::vector<std::string> stores;
  std::string socket_path;       // default: client::wire::default_socket_path()
  uint64_t mem_bytes = 0;        // the segment; 0: default_mem_bytes()
  uint64_t disk_bytes = 0;       // the disk tier; 0: none
  std::string spill_dir;         // where the disk tier lives (when disk_bytes > 0)
  // --disk or --spill-dir given: a disk tier that cannot open is an error at start, not a
  // logged "running without one" (the default tier still falls back to none).
  bool disk_required = false;
  int workers = 0;               // 0: one per core
  std::string group;             // grant this group access (segment 0640, socket 0660)
  uint32_t lfu_log_factor = 10;  // lfu.h
  uint32_t decay_seconds = 60;   // lfu.h: one counter step off per idle period
  bool prefault = true;
  bool prefetch = true;
  // Per store: the interiors the aprons are copied from (storage/reconstruct.h).
  uint64_t apron_cache_bytes = 64ull << 20;
  // Connection limits (daemon/README.md, Budgets): a connection without hello after
  // handshake_timeout_ms is closed; one uid holds at most max_connections_per_uid; all
  // connections together queue at most max_output_total_bytes of replies.
  int handshake_timeout_ms = 5000;
  uint32_t max_connections_per_uid = 192;
  uint64_t max_output_total_bytes = 64ull << 20;
};

// An eighth of physical memory, at least 64 MiB and at most 16 GiB.
uint64_t default_mem_bytes();
// "$XDG_CACHE_HOME/voltree/spill" or "$HOME/.cache/voltree/spill".
std::string default_spill_dir();

// The socket a daemon would serve on (`socket_path`, or the default when empty), checked
// before it is used: its folder is trusted (storage/secure_dir.h), and no program listens
// on it yet (Unavailable, "... is taken"). Daemon::Start checks; voltreed checks first too,
// before it pre-faults its heap.
Status check_socket_free(const std::string& socket_path);

class Daemon {
 public:
  static Result<std::unique_ptr<Daemon>> Start(const DaemonOptions& options);
  ~Daemon();

  // Serves until stop_fd is readable (a signalfd) or stop() is called.
  Status run(int stop_fd);
  void stop();

 private:
  Daemon() = default;
  struct Parts;
  std::unique_ptr<Parts> parts_;
};

}  // namespace voltree::daemon
