// BackgroundBlockSource: a BlockSource whose acquire() never blocks, over one that does
// (the local source rebuilds a whole cut inside acquire). A worker thread fetches the cut
// from the inner source in small batches, in the cut's order, newest lease first; poll()
// takes in what arrived. So a viewer with no daemon refines progressively as with one
// (issue 15 item 4). Destroying a lease drops what it had not fetched yet.
//
// Thread-safety: acquire from one thread at a time; the inner source is used only by the
// worker. A Lease is used by one thread at a time.
#pragma once

#include <memory>

#include "storage/block_source.h"

namespace voltree {

// `batch`: blocks per inner acquire (the unit of progress and of cancellation).
std::unique_ptr<BlockSource> make_background_block_source(std::unique_ptr<BlockSource> inner,
                                                          int batch = 8);

}  // namespace voltree
