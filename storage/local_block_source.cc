// The in-process BlockSource: rebuilds blocks from the store, keeping recently used
// blocks (and their ancestors, which every rebuild needs) in a small LRU cache.
#include <algorithm>
#include <cstring>
#include <list>
#include <mutex>
#include <unordered_map>

#include "storage/block_source.h"
#include "storage/reconstruct.h"

namespace voltree {
namespace {

class LocalSource;

class LocalLease final : public Lease {
 public:
  LocalLease(std::vector<BlockView> views, std::vector<std::shared_ptr<std::vector<char>>> hold,
             std::vector<NodeId> failed, Status first_failure)
      : views_(std::move(views)),
        hold_(std::move(hold)),
        failed_(std::move(failed)),
        first_failure_(std::move(first_failure)) {}
  const std::vector<BlockView>& ready() const override { return views_; }
  size_t pending() const override { return 0; }
  const std::vector<NodeId>& failed() const override { return failed_; }
  Status wait_all(std::chrono::milliseconds) override { return first_failure_; }
  Result<size_t> poll() override {
    if (!first_failure_.ok()) return first_failure_;
    return size_t{0};
  }

 private:
  std::vector<BlockView> views_;
  // Shared ownership pins the buffers: eviction from the cache never frees a leased block.
  std::vector<std::shared_ptr<std::vector<char>>> hold_;
  std::vector<NodeId> failed_;
  Status first_failure_;
};

class LocalSource final : public BlockSource {
 public:
  LocalSource(const Store& store, size_t cache_bytes)
      : store_(store), rec_(store), capacity_(std::max<size_t>(1, cache_bytes / rec_.block_bytes())) {}

  const char* kind() const override { return "local"; }
  // Two leases of a quarter of the cache each leave half of it to the ancestors the next
  // rebuilds need: what a lease holds beyond the cache would be memory the bound misses.
  size_t max_batch_blocks() const override { return std::max<size_t>(capacity_ / 4, 1); }

  Result<std::unique_ptr<Lease>> acquire(const std::vector<NodeId>& cut) override {
    const Layout& layout = store_.layout();
    std::vector<BlockView> views;
    std::vector<std::shared_ptr<std::vector<char>>> hold;
    views.reserve(cut.size());
    hold.reserve(cut.size());
    std::lock_guard<std::mutex> lock(mu_);
    std::vector<NodeId> failed;
    Status first_failure;
    for (NodeId n : cut) {
      if (!layout.exists(n)) return Status::InvalidArgument(n.ToString() + ": not in the store");
      auto got = get(n);
      if (!got.ok() && got.status().IsCorruption()) {
        // Damaged data at n or an ancestor: the lease says so, and serves the rest.
        if (first_failure.ok())
          first_failure = Status::Corruption(n.ToString() + " could not be rebuilt: " + got.status().message() +
                                             " (voltree verify STORE lists the damaged blocks)");
        failed.push_back(n);
        continue;
      }
      ASSIGN_OR_RETURN(auto buf, std::move(got));
      BlockView v;
      v.id = n;
      v.voxels = buf->data();
      v.dtype = store_.meta().dtype;
      v.dims = layout.apron_dims();
      v.level = n.level();
      v.world_box = layout.world_box(n);
      views.push_back(v);
      hold.push_back(std::move(buf));
    }
    return std::unique_ptr<Lease>(
        new LocalLease(std::move(views), std::move(hold), std::move(failed), std::move(first_failure)));
  }

 private:
  using Buffer = std::shared_ptr<std::vector<char>>;

  // REQUIRES: mu_ held.
  Result<Buffer> get(NodeId n) {
    auto it = map_.find(n);
    if (it != map_.end()) {
      lru_.splice(lru_.begin(), lru_, it->second.pos);
      return it->second.buf;
    }
    Buffer parent;
    if (n.level() > 0) {
      ASSIGN_OR_RETURN(parent, get(store_.layout().parent(n)));
    }
    auto buf = std::make_shared<std::vector<char>>(rec_.block_bytes());
    RETURN_IF_ERROR(rec_.from_parent(n, parent ? parent->data() : nullptr, buf->data()));
    lru_.push_front(n);
    map_[n] = {buf, lru_.begin()};
    while (map_.size() > capacity_) {
      map_.erase(lru_.back());
      lru_.pop_back();
    }
    return buf;
  }

  struct Entry {
    Buffer buf;
    std::list<NodeId>::iterator pos;
  };
  const Store& store_;
  Reconstructor rec_;
  size_t capacity_;
  std::mutex mu_;
  std::list<NodeId> lru_;
  std::unordered_map<NodeId, Entry> map_;
};

}  // namespace

std::unique_ptr<BlockSource> make_local_block_source(const Store& store, size_t cache_bytes) {
  return std::make_unique<LocalSource>(store, cache_bytes);
}

}  // namespace voltree
