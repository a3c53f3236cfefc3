// VisibilityBoard: the latest per-node visibility each client published for its current
// view (kPublishVisibility), summed per node over the clients, so that several viewers
// looking at the same region make it count more. When the daemon is idle it prefetches
// the children of the most visible nodes (server.cc): the blocks a viewer zooming in will
// ask for next.
//
// Memory: at most kMaxCutBlocks entries per (connection, dataset); a connection's entries
// go when it closes. Thread-safety: server thread only.
#pragma once

#include <cstdint>
#include <map>
#include <utility>
#include <vector>

#include "client/protocol.h"
#include "storage/node_id.h"

namespace voltree::daemon {

class VisibilityBoard {
 public:
  // Replaces what `conn` published before for `dataset`. Entries with value 0 are dropped.
  void publish(uint64_t conn, uint32_t dataset, const client::wire::VisibilityEntry* entries,
               uint32_t count);
  void forget(uint64_t conn);

  // Bumped on every change; the server prefetches again only after a change.
  uint64_t version() const { return version_; }
  // Datasets with anything published.
  std::vector<uint32_t> datasets() const;
  // The `max` nodes of `dataset` with the highest summed visibility, best first.
  std::vector<std::pair<NodeId, float>> top(uint32_t dataset, size_t max) const;

 private:
  // (conn, dataset) -> entries
  std::map<std::pair<uint64_t, uint32_t>, std::vector<std::pair<NodeId, float>>> published_;
  uint64_t version_ = 0;
};

}  // namespace voltree::daemon
