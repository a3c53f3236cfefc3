#include "daemon/catalogue.h"

#include <sys/stat.h>
#include <xxhash.h>

#include <climits>
#include <cstdlib>

namespace voltree::daemon {

std::string canonical_path(const std::string& path) {
  char buf[PATH_MAX];
  if (::realpath(path.c_str(), buf)) return buf;
  return path;
}

Result<uint64_t> store_fingerprint(const Store& store) {
  std::string meta = store_meta_to_json(store.meta());
  XXH64_state_t* st = XXH64_createState();
  XXH64_reset(st, 0x766f6c74726565ull);
  XXH64_update(st, meta.data(), meta.size());
  // The LMDB environment is a directory holding data.mdb (or a single file).
  struct stat sb;
  std::string data = store.path() + "/data.mdb";
  if (::stat(data.c_str(), &sb) != 0 && ::stat(store.path().c_str(), &sb) != 0) {
    XXH64_freeState(st);
    return Status::IoError("cannot stat store " + store.path());
  }
  int64_t facts[3] = {static_cast<int64_t>(sb.st_size), static_cast<int64_t>(sb.st_mtim.tv_sec),
                      static_cast<int64_t>(sb.st_mtim.tv_nsec)};
  XXH64_update(st, facts, sizeof(facts));
  uint64_t h = XXH64_digest(st);
  XXH64_freeState(st);
  return h;
}

Status Catalogue::add(const std::string& path, size_t apron_cache_bytes) {
  std::string canon = canonical_path(path);
  if (find_by_path(canon)) return Status::InvalidArgument("store " + path + " given twice");
  auto d = std::make_unique<Dataset>();
  d->id = static_cast<uint32_t>(datasets_.size());
  d->path = canon;
  ASSIGN_OR_RETURN(d->store, Store::Open(canon));
  d->reconstructor = std::make_unique<Reconstructor>(*d->store, apron_cache_bytes);
  d->geometry = client::wire::NodeGeometry(d->store->layout());
  ASSIGN_OR_RETURN(d->fingerprint, store_fingerprint(*d->store));
  if (find_by_fingerprint(d->fingerprint)) {
    return Status::InvalidArgument("store " + path + " is the same store as one given before");
  }
  d->block_bytes = static_cast<uint32_t>(d->reconstructor->block_bytes());
  datasets_.push_back(std::move(d));
  return Status::Ok();
}

const Dataset* Catalogue::find_by_path(const std::string& path) const {
  std::string canon = canonical_path(path);
  for (const auto& d : datasets_) {
    if (d->path == canon) return d.get();
  }
  return nullptr;
}

const Dataset* Catalogue::find_by_fingerprint(uint64_t fingerprint) const {
  for (const auto& d : datasets_) {
    if (d->fingerprint == fingerprint) return d.get();
  }
  return nullptr;
}

uint32_t Catalogue::max_block_bytes() const {
  uint32_t m = 0;
  for (const auto& d : datasets_) m = std::max(m, d->block_bytes);
  return m;
}

}  // namespace voltree::daemon
