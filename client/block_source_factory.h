// connect_or_local: how every tool gets its BlockSource. When a voltreed answers on the
// socket and serves the store, the daemon's source (shared, zero-copy); otherwise the
// local one (in-process reconstruction with a private cache), so every tool works with
// no daemon running. The fallback is only for the default socket: a socket the user
// named (--socket) must answer and serve the store, or the call fails, so a mistyped
// path is an error and not a silently slower, private cache. The daemon's source survives a
// restart of the daemon (client/reconnecting_source.h): it reconnects, or on the default
// socket falls back to local reconstruction then.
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
// Errors: Unavailable when socket_path is named and no daemon there serves the store;
// those of Store::Open when the local fallback cannot open it.
Result<std::unique_ptr<BlockSource>> connect_or_local(
    const std::string& store_path, const std::string& socket_path = "",
    size_t local_cache_bytes = kDefaultLocalCacheBytes);

// The same over a store the caller has open; `store` must outlive the returned source.
// Errors: Unavailable when socket_path is named and no daemon there serves the store.
Result<std::unique_ptr<BlockSource>> connect_or_local(
    const Store& store, const std::string& socket_path = "",
    size_t local_cache_bytes = kDefaultLocalCacheBytes);

// One line for the user: where the blocks come from ("voltreed at SOCKET", "local
// reconstruction (no voltreed serves the store at SOCKET)"), and, for a source that
// outlived its daemon, what happened ("local reconstruction since voltreed at SOCKET went
// away", "voltreed at SOCKET (reconnected N times)").
std::string describe_source(const BlockSource& source, const std::string& socket_path);

}  // namespace voltree::client
