// ReconnectingSource: the daemon's BlockSource for tools that outlive a daemon (a viewer
// left open on a long-running workstation while voltreed is restarted or upgraded).
//
// When the connection breaks, the next acquire, poll or wait_all reconnects once to the
// same socket and reopens the store (the same file: fingerprints compared). When no daemon
// answers there, or it serves another version of the store, a default socket falls back to
// local reconstruction and a socket the user named fails with Unavailable, as
// connect_or_local does at start. A lease whose connection broke acquires its cut again on
// the new source; the views it handed out before stay readable until it is destroyed (the
// old segment stays mapped while its connection object lives).
//
// Thread-safety: as DaemonBlockSource. Two threads that find the same break reconnect once.
#pragma once

#include <functional>
#include <memory>
#include <mutex>
#include <string>

#include "client/daemon_block_source.h"
#include "storage/block_source.h"

namespace voltree::client {

class ReconnectingSource final : public BlockSource {
 public:
  // The local source to fall back to; null for a named socket (no fallback).
  using LocalFallback = std::function<Result<std::unique_ptr<BlockSource>>()>;

  ReconnectingSource(std::unique_ptr<DaemonBlockSource> first, std::string store_path, std::string socket_path,
                     uint64_t fingerprint, LocalFallback local);
  ~ReconnectingSource() override;

  Result<std::unique_ptr<Lease>> acquire(const std::vector<NodeId>& cut) override;
  Status publish_visibility(const std::vector<std::pair<NodeId, float>>& visibility) override;
  const char* kind() const override;
  // The current source's (a reconnect or the fallback may change it).
  size_t max_batch_blocks() const override;
  // How many times the connection was replaced (a reconnect or the fallback).
  int replacements() const;
  int reconnections() const override { return replacements(); }

  struct Shared;  // the current source, shared with the leases (which may outlive this)

 private:
  std::shared_ptr<Shared> shared_;
};

}  // namespace voltree::client
