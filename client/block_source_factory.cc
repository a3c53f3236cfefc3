#include "client/block_source_factory.h"

#include <spdlog/spdlog.h>

#include "client/client.h"
#include "client/daemon_block_source.h"

namespace voltree::client {

namespace {

// The daemon's source for store_path, or null (logged at debug level: no daemon is the
// normal case for a tool run alone).
std::unique_ptr<BlockSource> try_daemon(const std::string& store_path,
                                        const std::string& socket_path) {
  auto c = Client::Connect(socket_path, std::chrono::milliseconds(2000));
  if (!c.ok()) {
    spdlog::debug("no daemon ({}); reconstructing locally", c.status().ToString());
    return nullptr;
  }
  auto src = DaemonBlockSource::Open(std::move(c).value(), store_path);
  if (!src.ok()) {
    spdlog::debug("daemon does not serve {} ({}); reconstructing locally", store_path,
                  src.status().ToString());
    return nullptr;
  }
  return std::move(src).value();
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

 private:
  std::unique_ptr<Store> store_;
  std::unique_ptr<BlockSource> inner_;  // declared after store_: destroyed first
};

}  // namespace

Result<std::unique_ptr<BlockSource>> connect_or_local(const std::string& store_path,
                                                      const std::string& socket_path,
                                                      size_t local_cache_bytes) {
  if (auto d = try_daemon(store_path, socket_path)) return d;
  ASSIGN_OR_RETURN(std::unique_ptr<Store> store, Store::Open(store_path));
  return std::unique_ptr<BlockSource>(
      new OwningLocalSource(std::move(store), local_cache_bytes));
}

std::unique_ptr<BlockSource> connect_or_local(const Store& store,
                                              const std::string& socket_path,
                                              size_t local_cache_bytes) {
  if (auto d = try_daemon(store.path(), socket_path)) return d;
  return make_local_block_source(store, local_cache_bytes);
}

}  // namespace voltree::client
