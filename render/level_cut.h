// The cut used until LOD selection (PAPER.md §7, the LOD issue) chooses one: a whole level
// of the tree, the deepest whose node count fits the budget.
#pragma once

#include <chrono>
#include <cstdint>
#include <vector>

#include "render/camera.h"
#include "render/renderer.h"
#include "storage/block_source.h"
#include "storage/layout.h"
#include "storage/node_id.h"

namespace voltree::render {

// The deepest level with at most `budget` nodes (budget 0: the leaves, full resolution);
// the root when even level 1 does not fit. Returns the level.
int level_for_budget(const Layout& layout, int64_t budget);
std::vector<NodeId> level_cut(const Layout& layout, int64_t budget);

// Acquires `cut` from `source` (in the given order: its priority), waits up to `timeout`
// for every block, and draws it. Errors: those of the source (Unavailable on timeout) and
// of the renderer.
Result<FrameStats> draw_from_source(Renderer& renderer, BlockSource& source,
                                    const std::vector<NodeId>& cut, const Camera& camera,
                                    std::chrono::milliseconds timeout);

// Uploads the full-resolution volume for Renderer::draw_single from the leaves of `source`.
Status load_single_volume(Renderer& renderer, BlockSource& source, std::chrono::milliseconds timeout);

}  // namespace voltree::render
