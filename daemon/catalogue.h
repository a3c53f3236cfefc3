// Catalogue: the stores the daemon serves (the STORE... arguments of voltreed), each
// opened read-only once for the daemon's lifetime, with its reconstructor and a content
// fingerprint that keys its blocks in the disk tier across restarts.
//
// Thread-safety: built before the server starts, then read-only; Dataset pointers stay
// valid for the catalogue's lifetime and may be used from every thread (Store and
// Reconstructor are thread-safe).
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "client/protocol.h"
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
};

// XXH64 over the store's meta header and its data file's size and modification time: a
// re-imported store at the same path gets a new fingerprint, so its old spilled blocks
// are never served for it.
Result<uint64_t> store_fingerprint(const Store& store);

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
  // By any path naming the store (canonicalised); nullptr if not served.
  const Dataset* find_by_path(const std::string& path) const;
  const Dataset* find_by_fingerprint(uint64_t fingerprint) const;
  uint32_t max_block_bytes() const;

 private:
  std::vector<std::unique_ptr<Dataset>> datasets_;
};

// realpath(path), or path itself when it cannot be resolved.
std::string canonical_path(const std::string& path);

}  // namespace voltree::daemon
