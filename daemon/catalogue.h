// Catalogue: the stores the daemon serves (the STORE... arguments of voltreed), each
// opened read-only once for the daemon's lifetime, with its reconstructor and a content
// fingerprint that keys its blocks in the disk tier across restarts.
//
// A store replaced on disk while served (`voltree import ... -o SAME --force`) is noticed when
// a client opens it: current() opens the new file as a new dataset (a new id and fingerprint)
// and serves that from then on; leases on the old dataset stay valid, and the old file stays
// open (and readable) for the daemon's lifetime.
//
// Thread-safety: add() before the server starts; afterwards only the server's thread calls
// current() (the one mutation) and the lookups. Dataset pointers stay valid for the
// catalogue's lifetime and may be used from every thread (Store and Reconstructor are
// thread-safe).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "client/protocol.h"
#include "daemon/segment.h"
#include "storage/reconstruct.h"
#include "storage/status.h"
#include "storage/store.h"

namespace voltree::daemon {

struct Dataset {
  uint32_t id = 0;
  std::string path;  // canonical (realpath)
  std::unique_ptr<Store> store;
  std::unique_ptr<Reconstructor> reconstructor;
  client::wire::NodeGeometry geometry;
  uint64_t fingerprint = 0;
  uint32_t block_bytes = 0;
  // Its slot size class in the segment (segment.h, SlotPlan), set before it is served.
  uint32_t slot_class = 0;
};


class Catalogue {
 public:
  // Opens a store. Errors: those of Store::Open; InvalidArgument for a store served twice.
  // apron_cache_bytes: the store's Reconstructor's cache of rebuilt interiors, which
  // aprons are assembled from (storage/reconstruct.h).
  Status add(const std::string& path, size_t apron_cache_bytes = Reconstructor::kDefaultNeighbourCacheBytes);

  size_t size() const { return datasets_.size(); }
  const Dataset* get(uint32_t id) const {
    return id < datasets_.size() ? datasets_[id].get() : nullptr;
  }
  // By any path naming the store (canonicalised): the newest dataset of that path; nullptr
  // if not served.
  const Dataset* find_by_path(const std::string& path) const;
  // The dataset to serve for `path` now: find_by_path(path), or, when the store's data file
  // at that path is no longer the one that dataset reads, the new file opened as a new
  // dataset. Errors: NotFound (not served), those of Store::Open for the new file, and
  // Unavailable when the new store's blocks fit no slot class of `plan` (the segment's
  // classes, fixed at start); the new dataset gets the smallest class that holds them.
  Result<const Dataset*> current(const std::string& path, const SlotPlan& plan);
  // Gives every dataset its slot class (after the segment is made).
  void assign_classes(const SlotPlan& plan);
  // The block sizes served (one per dataset).
  std::vector<uint64_t> block_sizes() const;
  const Dataset* find_by_fingerprint(uint64_t fingerprint) const;
  uint32_t max_block_bytes() const;

 private:
  Status open_dataset(const std::string& canonical);

  std::vector<std::unique_ptr<Dataset>> datasets_;
  size_t apron_cache_bytes_ = Reconstructor::kDefaultNeighbourCacheBytes;
};

// realpath(path), or path itself when it cannot be resolved.
std::string canonical_path(const std::string& path);

}  // namespace voltree::daemon
