#include "client/reconnecting_source.h"

#include <spdlog/spdlog.h>

namespace voltree::client {

struct ReconnectingSource::Shared {
  std::string store_path, socket_path;  // socket_path "" = the default socket
  uint64_t fingerprint = 0;
  LocalFallback local;
  mutable std::mutex mu;
  std::shared_ptr<BlockSource> current;
  int replacements = 0;

  std::shared_ptr<BlockSource> get() const {
    std::lock_guard<std::mutex> l(mu);
    return current;
  }

  // True when `src` is the daemon's and its connection is gone.
  static bool lost(const BlockSource& src) { return src.connection_lost(); }

  // The source after `broken`: the current one if another thread replaced it already,
  // else a new connection, else (default socket) the local fallback.
  Result<std::shared_ptr<BlockSource>> replace(const std::shared_ptr<BlockSource>& broken) {
    std::lock_guard<std::mutex> l(mu);
    if (current != broken) return current;
    const std::string where = socket_path.empty() ? wire::default_socket_path() : socket_path;
    Status why = Status::Ok();
    if (auto c = Client::Connect(socket_path, std::chrono::milliseconds(2000)); c.ok()) {
      auto d = DaemonBlockSource::Open(std::move(c).value(), store_path, fingerprint);
      if (d.ok()) {
        spdlog::warn("the connection to voltreed at {} broke; reconnected", where);
        current = std::shared_ptr<BlockSource>(std::move(d).value());
        ++replacements;
        return current;
      }
      why = d.status();
    } else {
      why = c.status();
    }
    if (!local) {
      return Status::Unavailable("the connection to voltreed at " + where + " broke and it does not serve " +
                                 store_path + " again (" + why.ToString() + ")");
    }
    ASSIGN_OR_RETURN(std::unique_ptr<BlockSource> fallback, local());
    spdlog::warn("the connection to voltreed at {} broke and no daemon serves the store there again ({}); "
                 "reconstructing locally",
                 where, why.ToString());
    current = std::shared_ptr<BlockSource>(std::move(fallback));
    ++replacements;
    return current;
  }
};

namespace {

// A lease that acquires its cut again when its connection breaks.
class ReconnectingLease final : public Lease {
 public:
  ReconnectingLease(std::shared_ptr<ReconnectingSource::Shared> shared, std::shared_ptr<BlockSource> from,
                    std::unique_ptr<Lease> inner, std::vector<NodeId> cut)
      : shared_(std::move(shared)), from_(std::move(from)), inner_(std::move(inner)), cut_(std::move(cut)) {}

  const std::vector<BlockView>& ready() const override { return inner_->ready(); }
  size_t pending() const override { return inner_->pending(); }
  const std::vector<NodeId>& failed() const override { return inner_->failed(); }
  Status check() const override { return inner_->check(); }

  Result<size_t> poll() override {
    auto r = inner_->poll();
    if (r.ok() || !ReconnectingSource::Shared::lost(*from_)) return r;
    RETURN_IF_ERROR(acquire_again());
    ASSIGN_OR_RETURN(const size_t more, inner_->poll());
    (void)more;
    return inner_->ready().size();  // every view is new to the caller
  }

  Status wait_all(std::chrono::milliseconds timeout) override {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    Status s = inner_->wait_all(timeout);
    if (s.ok() || !ReconnectingSource::Shared::lost(*from_)) return s;
    RETURN_IF_ERROR(acquire_again());
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    return inner_->wait_all(std::max(left, std::chrono::milliseconds(0)));
  }

 private:
  Status acquire_again() {
    ASSIGN_OR_RETURN(std::shared_ptr<BlockSource> next, shared_->replace(from_));
    ASSIGN_OR_RETURN(std::unique_ptr<Lease> lease, next->acquire(cut_));
    retired_.push_back(std::move(inner_));  // its views stay valid while this lease lives
    inner_ = std::move(lease);
    from_ = std::move(next);
    return Status::Ok();
  }

  std::shared_ptr<ReconnectingSource::Shared> shared_;
  std::shared_ptr<BlockSource> from_;
  std::unique_ptr<Lease> inner_;
  std::vector<std::unique_ptr<Lease>> retired_;
  std::vector<NodeId> cut_;
};

}  // namespace

ReconnectingSource::ReconnectingSource(std::unique_ptr<DaemonBlockSource> first, std::string store_path,
                                       std::string socket_path, uint64_t fingerprint, LocalFallback local)
    : shared_(std::make_shared<Shared>()) {
  shared_->store_path = std::move(store_path);
  shared_->socket_path = std::move(socket_path);
  shared_->fingerprint = fingerprint;
  shared_->local = std::move(local);
  shared_->current = std::shared_ptr<BlockSource>(std::move(first));
}

ReconnectingSource::~ReconnectingSource() = default;

Result<std::unique_ptr<Lease>> ReconnectingSource::acquire(const std::vector<NodeId>& cut) {
  std::shared_ptr<BlockSource> src = shared_->get();
  auto r = src->acquire(cut);
  if (!r.ok() && Shared::lost(*src)) {
    ASSIGN_OR_RETURN(src, shared_->replace(src));
    r = src->acquire(cut);
  }
  if (!r.ok()) return r.status();
  return std::unique_ptr<Lease>(std::make_unique<ReconnectingLease>(shared_, src, std::move(r).value(), cut));
}

Status ReconnectingSource::publish_visibility(const std::vector<std::pair<NodeId, float>>& visibility) {
  std::shared_ptr<BlockSource> src = shared_->get();
  Status s = src->publish_visibility(visibility);
  if (s.ok() || !Shared::lost(*src)) return s;
  ASSIGN_OR_RETURN(src, shared_->replace(src));
  return src->publish_visibility(visibility);
}

const char* ReconnectingSource::kind() const { return shared_->get()->kind(); }
size_t ReconnectingSource::max_batch_blocks() const { return shared_->get()->max_batch_blocks(); }


int ReconnectingSource::replacements() const {
  std::lock_guard<std::mutex> l(shared_->mu);
  return shared_->replacements;
}

}  // namespace voltree::client
