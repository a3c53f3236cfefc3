#include "client/daemon_block_source.h"

#include <algorithm>
#include <mutex>

namespace voltree::client {

// The buffers of one lease, recycled through the source: a viewer acquires a cut per
// frame, and fresh ~100 KB vectors each time would be fresh pages each time (the heap
// gives them back to the kernel on free).
struct LeaseBuffers {
  std::vector<NodeId> cut;
  std::vector<wire::CutEntry> entries;
  Client::Acquired acquired;
  std::vector<BlockView> views;
  std::vector<wire::ReadyEntry> scratch;
};

class BufferPool {
 public:
  std::unique_ptr<LeaseBuffers> take() {
    std::lock_guard<std::mutex> l(mu_);
    if (free_.empty()) return std::make_unique<LeaseBuffers>();
    auto b = std::move(free_.back());
    free_.pop_back();
    return b;
  }
  void give(std::unique_ptr<LeaseBuffers> b) {
    std::lock_guard<std::mutex> l(mu_);
    if (free_.size() < 8) free_.push_back(std::move(b));
  }

 private:
  std::mutex mu_;
  std::vector<std::unique_ptr<LeaseBuffers>> free_;
};

namespace {

class DaemonLease final : public Lease {
 public:
  DaemonLease(std::shared_ptr<Client> client, std::shared_ptr<const DatasetInfo> info,
              const wire::NodeGeometry& geometry, std::shared_ptr<BufferPool> pool,
              std::unique_ptr<LeaseBuffers> buf)
      : client_(std::move(client)),
        info_(std::move(info)),
        geometry_(geometry),
        pool_(std::move(pool)),
        buf_(std::move(buf)),
        cut_(buf_->cut),
        views_(buf_->views),
        scratch_(buf_->scratch),
        lease_(buf_->acquired.lease) {}
  ~DaemonLease() override {
    // Fails only on a broken connection, whose pins the daemon has dropped already.
    (void)client_->release(lease_);
    pool_->give(std::move(buf_));
  }

  const std::vector<BlockView>& ready() const override { return views_; }
  size_t pending() const override { return pending_; }
  const std::vector<NodeId>& failed() const override { return failed_; }

  Status add(uint32_t index, uint32_t slot) {
    const SegmentView& seg = client_->segment();
    const wire::SlotInfo& si = seg.slot_info(slot);
    const NodeId id = cut_[index];
    // The daemon writes SlotInfo, then makes the generation even, before it names a slot;
    // an odd or changing generation or a mismatch is a daemon bug (or a slot reused after
    // the connection was lost), and serving it would be serving the wrong block.
    const uint64_t gen = seg.generation(slot);
    const bool match =
        si.node == id.raw() && si.dataset == info_->id && si.bytes == info_->block_bytes;
    // Where its bytes are: a slot's offset changes with its chunk's class (protocol.h).
    const uint8_t* voxels = seg.slot(slot, info_->block_bytes);
    __atomic_thread_fence(__ATOMIC_ACQUIRE);
    if ((gen & 1) || !match || !voxels ||
        __atomic_load_n(seg.generation_word(slot), __ATOMIC_RELAXED) != gen) {
      return Status::Internal("slot " + std::to_string(slot) + " does not hold " +
                              id.ToString() + " (generation " + std::to_string(gen) + ")");
    }
    BlockView v;
    v.generation = seg.generation_word(slot);
    v.expected_generation = gen;
    v.id = id;
    v.voxels = voxels;
    v.dtype = info_->dtype;
    v.dims = Dims3{info_->block.x + 2, info_->block.y + 2, info_->block.z + 2};
    v.level = id.level();
    v.world_box = geometry_.world_box(id.raw());
    views_.push_back(v);
    return Status::Ok();
  }

  Status start() {
    const Client::Acquired& a = buf_->acquired;
    pending_ = a.pending;
    views_.clear();
    views_.reserve(cut_.size());
    for (const auto& r : a.ready) RETURN_IF_ERROR(add(r.index, r.slot));
    return Status::Ok();
  }

  // A block the daemon could not rebuild fails the poll that learns of it (and every one
  // after), as the local source's does: a viewer polls and never waits for all.
  Result<size_t> poll() override {
    auto r = take(std::chrono::milliseconds(0));
    if (r.ok() && !first_error_.ok()) return first_error_;
    return r;
  }

  Status wait_all(std::chrono::milliseconds timeout) override {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (pending_ > 0) {
      auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
          deadline - std::chrono::steady_clock::now());
      if (left.count() <= 0) {
        return Status::Unavailable(std::to_string(pending_) + " blocks not ready in time");
      }
      auto r = take(left);
      if (!r.ok()) return r.status();
    }
    RETURN_IF_ERROR(first_error_);
    return check();
  }

  Status check() const override {
    // A daemon that closed the connection dropped the lease's pins: its slots may be
    // reused at any time, even where they have not been yet.
    if (!client_->connected()) {
      return Status::Unavailable("lease " + std::to_string(lease_) +
                                 ": the connection to voltreed was lost; its " +
                                 std::to_string(views_.size()) + " blocks are no longer pinned");
    }
    for (const BlockView& v : views_) RETURN_IF_ERROR(v.check());
    return Status::Ok();
  }

 private:
  Result<size_t> take(std::chrono::milliseconds timeout) {
    scratch_.clear();
    RETURN_IF_ERROR(client_->take_ready(lease_, &scratch_, timeout));
    size_t added = 0;
    for (const auto& e : scratch_) {
      if (pending_ == 0 || e.index >= cut_.size()) {
        return Status::Internal("voltreed announced more blocks than were pending");
      }
      --pending_;
      if (e.status != 0) {
        failed_.push_back(cut_[e.index]);
        if (first_error_.ok()) {
          // The daemon's Status code, said in words ("status 3" meant nothing to a user).
          std::string what;
          switch (static_cast<Status::Code>(e.status)) {
            case Status::Code::kCorruption: what = "damaged data"; break;
            case Status::Code::kIoError: what = "an I/O error"; break;
            case Status::Code::kNotFound: what = "a missing block"; break;
            default: what = "error " + std::to_string(e.status); break;
          }
          first_error_ = Status::Corruption(cut_[e.index].ToString() + " could not be rebuilt: the daemon met " + what +
                                            " there (its log says more; voltree verify STORE lists the damaged blocks)");
        }
        continue;
      }
      RETURN_IF_ERROR(add(e.index, e.slot));
      ++added;
    }
    return added;
  }

  std::shared_ptr<Client> client_;
  std::shared_ptr<const DatasetInfo> info_;
  const wire::NodeGeometry geometry_;
  std::shared_ptr<BufferPool> pool_;
  std::unique_ptr<LeaseBuffers> buf_;
  const std::vector<NodeId>& cut_;
  std::vector<BlockView>& views_;
  std::vector<wire::ReadyEntry>& scratch_;
  const uint32_t lease_;
  size_t pending_ = 0;
  std::vector<NodeId> failed_;
  Status first_error_;
};

}  // namespace

DaemonBlockSource::DaemonBlockSource(std::shared_ptr<Client> client, DatasetInfo info)
    : client_(std::move(client)),
      info_(std::make_shared<DatasetInfo>(std::move(info))),
      layout_(info_->dims, info_->block),
      pool_(std::make_shared<BufferPool>()) {
  geometry_ = wire::NodeGeometry(layout_);
}

DaemonBlockSource::~DaemonBlockSource() = default;

Result<std::unique_ptr<DaemonBlockSource>> DaemonBlockSource::Open(
    std::shared_ptr<Client> client, const std::string& store_path, uint64_t expected_fingerprint) {
  ASSIGN_OR_RETURN(DatasetInfo info, client->open(store_path));
  if (expected_fingerprint != 0 && info.fingerprint != expected_fingerprint) {
    return Status::Unavailable("voltreed serves another version of " + store_path +
                               " than this process opened (the store was replaced since)");
  }
  if (Layout(info.dims, info.block).levels() != info.levels) {
    return Status::Corruption("voltreed's geometry for " + store_path + " is inconsistent");
  }
  return std::unique_ptr<DaemonBlockSource>(new DaemonBlockSource(std::move(client), info));
}

size_t DaemonBlockSource::max_batch_blocks() const {
  const size_t half = std::max<size_t>(client_->segment().batch_blocks(info_->block_bytes) / 2, 1);
  return std::min<size_t>(half, wire::kMaxCutBlocks);
}

Result<std::unique_ptr<Lease>> DaemonBlockSource::acquire(const std::vector<NodeId>& cut) {
  std::unique_ptr<LeaseBuffers> buf = pool_->take();
  buf->entries.resize(cut.size());
  const float n = static_cast<float>(std::max<size_t>(cut.size(), 1));
  for (size_t i = 0; i < cut.size(); ++i) {
    if (!geometry_.exists(cut[i].raw())) {
      pool_->give(std::move(buf));
      return Status::InvalidArgument(cut[i].ToString() + " is not a node of " + info_->path);
    }
    buf->entries[i] = wire::CutEntry{cut[i].raw(), 1.0f - static_cast<float>(i) / n};
  }
  Status s = client_->acquire(info_->id, buf->entries.data(),
                              static_cast<uint32_t>(buf->entries.size()), &buf->acquired);
  if (!s.ok()) {
    pool_->give(std::move(buf));
    return s;
  }
  buf->cut.assign(cut.begin(), cut.end());
  auto lease = std::make_unique<DaemonLease>(client_, info_, geometry_, pool_, std::move(buf));
  RETURN_IF_ERROR(lease->start());
  return std::unique_ptr<Lease>(std::move(lease));
}

Status DaemonBlockSource::publish_visibility(
    const std::vector<std::pair<NodeId, float>>& visibility) {
  std::vector<wire::VisibilityEntry> e;
  e.reserve(visibility.size());
  for (const auto& [n, v] : visibility) {
    if (!geometry_.exists(n.raw())) {
      return Status::InvalidArgument(n.ToString() + " is not a node of " + info_->path);
    }
    if (!(v >= 0) || !std::isfinite(v)) {
      return Status::InvalidArgument("visibility must be finite and >= 0");
    }
    e.push_back(wire::VisibilityEntry{n.raw(), v});
  }
  // Keep the most visible entries if there are more than one message holds.
  if (e.size() > wire::kMaxCutBlocks) {
    std::partial_sort(e.begin(), e.begin() + wire::kMaxCutBlocks, e.end(),
                      [](const auto& a, const auto& b) { return a.value > b.value; });
    e.resize(wire::kMaxCutBlocks);
  }
  return client_->publish_visibility(info_->id, e.data(), static_cast<uint32_t>(e.size()));
}

}  // namespace voltree::client
