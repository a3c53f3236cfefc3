#include "client/block_source_factory.h"

#include <algorithm>
#include <spdlog/spdlog.h>

#include "client/client.h"
#include "client/daemon_block_source.h"
#include "client/protocol.h"
#include "client/reconnecting_source.h"

namespace voltree::client {

namespace {

std::string socket_or_default(const std::string& socket_path) {
  return socket_path.empty() ? wire::default_socket_path() : socket_path;
}

// The daemon's source for store_path; null when the default socket has no daemon or its
// daemon does not serve the store (logged at debug level: no daemon is the normal case for
// a tool run alone); Unavailable for the same on a socket the user named.
// The daemon's source survives a restart of the daemon (ReconnectingSource); `fallback`
// makes the local source it falls back to on the default socket.
Result<std::unique_ptr<BlockSource>> try_daemon(const std::string& store_path,
                                                const std::string& socket_path,
                                                uint64_t expected_fingerprint,
                                                ReconnectingSource::LocalFallback fallback) {
  const bool named = !socket_path.empty();
  auto c = Client::Connect(socket_path, std::chrono::milliseconds(2000));
  if (!c.ok()) {
    if (named) {
      return Status::Unavailable("no voltreed answers on --socket " + socket_path + " (" +
                                 c.status().ToString() +
                                 "); start it, or leave out --socket to reconstruct locally");
    }
    // No daemon is the normal case for a tool run alone; a socket we refuse to trust is not.
    if (c.status().code() == Status::Code::kUnavailable) {
      spdlog::debug("no daemon ({}); reconstructing locally", c.status().ToString());
    } else {
      spdlog::warn("not using the default voltreed socket: {}; reconstructing locally",
                   c.status().ToString());
    }
    return std::unique_ptr<BlockSource>();
  }
  auto src = DaemonBlockSource::Open(std::move(c).value(), store_path, expected_fingerprint);
  if (!src.ok() && src.status().code() == Status::Code::kUnavailable && !named) {
    spdlog::warn("{}; reconstructing locally", src.status().ToString());
    return std::unique_ptr<BlockSource>();
  }
  if (!src.ok()) {
    if (named) {
      return Status::Unavailable("the voltreed on " + socket_path + " does not serve " +
                                 store_path + " (" + src.status().ToString() +
                                 "); add the store to its command line, or leave out --socket");
    }
    spdlog::debug("daemon does not serve {} ({}); reconstructing locally", store_path,
                  src.status().ToString());
    return std::unique_ptr<BlockSource>();
  }
  ReconnectingSource::LocalFallback local;
  if (!named) local = std::move(fallback);
  return std::unique_ptr<BlockSource>(std::make_unique<ReconnectingSource>(
      std::move(src).value(), store_path, socket_path, expected_fingerprint, std::move(local)));
}

// The local source together with the store it reads.
class OwningLocalSource final : public BlockSource {
 public:
  OwningLocalSource(std::unique_ptr<Store> store, size_t cache_bytes)
      : store_(std::move(store)), inner_(make_local_block_source(*store_, cache_bytes)) {}
  Result<std::unique_ptr<Lease>> acquire(const std::vector<NodeId>& cut) override {
    return inner_->acquire(cut);
  }
  Status publish_visibility(const std::vector<std::pair<NodeId, float>>& v) override {
    return inner_->publish_visibility(v);
  }
  const char* kind() const override { return inner_->kind(); }
  size_t max_batch_blocks() const override { return inner_->max_batch_blocks(); }

 private:
  std::unique_ptr<Store> store_;
  std::unique_ptr<BlockSource> inner_;  // declared after store_: destroyed first
};

}  // namespace

Result<std::unique_ptr<BlockSource>> connect_or_local(const std::string& store_path,
                                                      const std::string& socket_path,
                                                      size_t local_cache_bytes) {
  auto local = [store_path, local_cache_bytes]() -> Result<std::unique_ptr<BlockSource>> {
    ASSIGN_OR_RETURN(std::unique_ptr<Store> store, Store::Open(store_path));
    return std::unique_ptr<BlockSource>(new OwningLocalSource(std::move(store), local_cache_bytes));
  };
  ASSIGN_OR_RETURN(std::unique_ptr<BlockSource> d, try_daemon(store_path, socket_path, 0, local));
  if (d) return d;
  return local();
}

Result<std::unique_ptr<BlockSource>> connect_or_local(const Store& store,
                                                      const std::string& socket_path,
                                                      size_t local_cache_bytes) {
  auto local = [&store, local_cache_bytes]() -> Result<std::unique_ptr<BlockSource>> {
    return make_local_block_source(store, local_cache_bytes);
  };
  ASSIGN_OR_RETURN(std::unique_ptr<BlockSource> d,
                   try_daemon(store.path(), socket_path, store.fingerprint(), local));
  if (d) return d;
  return local();
}

std::string describe_source(const BlockSource& source, const std::string& socket_path) {
  const std::string where = socket_or_default(socket_path);
  const bool reconnecting = source.reconnections() >= 0;
  const int replaced = std::max(0, source.reconnections());
  if (std::string(source.kind()) == "daemon") {
    if (replaced == 0) return "voltreed at " + where;
    return "voltreed at " + where + " (reconnected " + std::to_string(replaced) +
           (replaced == 1 ? " time)" : " times)");
  }
  // A reconnecting source starts on a daemon: local now means it fell back.
  if (reconnecting) return "local reconstruction since voltreed at " + where + " went away";
  return "local reconstruction (no voltreed serves the store at " + where + ")";
}

}  // namespace voltree::client
