// connect_or_local: how every tool gets its BlockSource. When a voltreed answers on the
// socket and serves the store, the daemon's source (shared, zero-copy); otherwise the
// local one (in-process reconstruction with a private cache), so every tool works with
// no daemon running.
#pragma once

#include <cstddef>
#include <memory>
#include <string>

#include "storage/block_source.h"
#include "storage/status.h"
#include "storage/store.h"

namespace voltree::client {

inline constexpr size_t kDefaultLocalCacheBytes = size_t{256} << 20;

// Opens the store for the local fallback itself (the returned source owns it).
// socket_path "" means the default (client/protocol.h: default_socket_path()).
// Errors: those of Store::Open when no daemon serves the store and it cannot be opened.
Result<std::unique_ptr<BlockSource>> connect_or_local(
    const std::string& store_path, const std::string& socket_path = "",
    size_t local_cache_bytes = kDefaultLocalCacheBytes);

// The same over a store the caller has open; `store` must outlive the returned source.
// Never fails: falls back to the local source.
std::unique_ptr<BlockSource> connect_or_local(const Store& store,
                                              const std::string& socket_path = "",
                                              size_t local_cache_bytes = kDefaultLocalCacheBytes);

}  // namespace voltree::client
