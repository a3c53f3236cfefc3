#include "daemon/catalogue.h"

#include <spdlog/spdlog.h>

#include "storage/series.h"

#include <climits>
#include <cstdlib>

namespace voltree::daemon {

std::string canonical_path(const std::string& path) {
  char buf[PATH_MAX];
  if (::realpath(path.c_str(), buf)) return buf;
  return path;
}

Status Catalogue::add(const std::string& path, size_t apron_cache_bytes) {
  if (is_series(path)) {  // a time series: every step is a store of its own
    ASSIGN_OR_RETURN(SeriesInfo series, open_series(path));
    for (const std::string& step : series.steps) RETURN_IF_ERROR(add(step, apron_cache_bytes));
    return Status::Ok();
  }
  std::string canon = canonical_path(path);
  if (find_by_path(canon)) return Status::InvalidArgument("store " + path + " given twice");
  apron_cache_bytes_ = apron_cache_bytes;
  return open_dataset(canon);
}

Status Catalogue::open_dataset(const std::string& canon) {
  auto d = std::make_unique<Dataset>();
  d->id = static_cast<uint32_t>(datasets_.size());
  d->path = canon;
  ASSIGN_OR_RETURN(d->store, Store::Open(canon));
  d->reconstructor = std::make_unique<Reconstructor>(*d->store, apron_cache_bytes_);
  // A damaged block costs its neighbours only their apron on its side: they are served, and
  // the log says which (voltree verify lists everything a damaged store loses).
  d->reconstructor->set_damage_listener([path = canon](NodeId block, NodeId damaged) {
    spdlog::warn("{}: {} served with its apron towards {} clamped: {} is damaged (voltree verify)", path,
                 block.ToString(), damaged.ToString(), damaged.ToString());
  });
  d->geometry = client::wire::NodeGeometry(d->store->layout());
  d->fingerprint = d->store->fingerprint();
  if (const Dataset* same = find_by_fingerprint(d->fingerprint)) {
    return Status::InvalidArgument("store " + canon + " is the same store as " + same->path);
  }
  d->block_bytes = static_cast<uint32_t>(d->reconstructor->block_bytes());
  datasets_.push_back(std::move(d));
  return Status::Ok();
}

const Dataset* Catalogue::find_by_path(const std::string& path) const {
  std::string canon = canonical_path(path);
  for (auto it = datasets_.rbegin(); it != datasets_.rend(); ++it) {
    if ((*it)->path == canon) return it->get();
  }
  return nullptr;
}

Result<const Dataset*> Catalogue::current(const std::string& path, const SlotPlan& plan) {
  const Dataset* ds = find_by_path(path);
  if (!ds) return Status::NotFound("voltreed does not serve " + path);
  auto now = Store::CurrentFileId(ds->path);
  if (!now.ok()) {
    // Gone, or mid-replacement: the old file is still open and whole, but it is no longer
    // what the path names, so serving it would hand out a store the user removed.
    return Status::NotFound(path + " is no longer there (" + now.status().ToString() + ")");
  }
  if (*now == ds->store->file_id()) return ds;
  const std::string canon = ds->path;
  RETURN_IF_ERROR(open_dataset(canon).WithContext(path + " changed on disk; reopening it"));
  const Dataset* fresh = datasets_.back().get();
  spdlog::info("{} changed on disk: serving the new store as dataset {} (dataset {} keeps its "
               "leases)",
               canon, fresh->id, ds->id);
  const uint32_t cls = plan.class_for(fresh->block_bytes);
  if (cls >= plan.classes()) {
    return Status::Unavailable(
        path + " was replaced by a store with " + std::to_string(fresh->block_bytes) +
        "-byte blocks, larger than voltreed's " + std::to_string(plan.strides.back()) +
        "-byte slots; restart voltreed to serve it");
  }
  datasets_.back()->slot_class = cls;
  return fresh;
}

const Dataset* Catalogue::find_by_fingerprint(uint64_t fingerprint) const {
  for (const auto& d : datasets_) {
    if (d->fingerprint == fingerprint) return d.get();
  }
  return nullptr;
}

void Catalogue::assign_classes(const SlotPlan& plan) {
  for (auto& d : datasets_) d->slot_class = std::min(plan.class_for(d->block_bytes), plan.classes() - 1);
}

std::vector<uint64_t> Catalogue::block_sizes() const {
  std::vector<uint64_t> v;
  for (const auto& d : datasets_) v.push_back(d->block_bytes);
  return v;
}

uint32_t Catalogue::max_block_bytes() const {
  uint32_t m = 0;
  for (const auto& d : datasets_) m = std::max(m, d->block_bytes);
  return m;
}

}  // namespace voltree::daemon
