// The offline oracle of `voltree compare` (issue 14): how far any importance metric could
// go. From the root, step by step, it refines the node of the cut whose refinement removes
// the most rendered pixels with ΔE >= 6 against the full-resolution reference, per block
// the refinement adds (every candidate is rendered: it knows the answer a metric must
// guess). Ties (no candidate removes a pixel) fall back to the screen-space order. Greedy
// with lazy re-evaluation: a candidate's gain is measured when it enters the cut and
// re-measured only when it reaches the top of the queue with a gain measured before the
// last refinement. Like the LOD's, its refinements form one order, so the cut for a budget
// is the longest prefix that fits and cuts are nested.
#pragma once

#include <cstdint>
#include <vector>

#include "render/camera.h"
#include "render/frame.h"
#include "render/image.h"
#include "render/lod.h"
#include "storage/status.h"

namespace voltree::tools {

struct OracleRun {
  std::vector<int32_t> refined;      // dense node indices, in order
  std::vector<int64_t> blocks;       // the cut's size after each refinement
  std::vector<double> pct_ge_6;      // its % of pixels with ΔE >= 6 after each refinement
  int64_t root_blocks = 0;           // 1, or 0 when the root is empty or outside
  double root_pct_ge_6 = 0;
  int64_t renders = 0;               // images rendered to measure gains
};

// REQUIRES: `selector` has the pipeline's TF and the MSE errors (the tie order: screen).
// Stops when the next refinement would exceed `max_blocks`, when the cut reaches
// `stop_pct` or when nothing is left to refine.
// per_block: the gain is the pixels removed per block the refinement adds; else the pixels
// removed.
Result<OracleRun> run_oracle(render::FramePipeline& pipeline, const render::LodSelector& selector,
                             const render::FrameRequest& request, const render::Image& reference,
                             int64_t max_blocks, double stop_pct, bool per_block = true);

// The oracle's cut for `budget` blocks (0: the whole run), front to back for `camera`.
std::vector<NodeId> oracle_cut(const OracleRun& run, const render::LodSelector& selector,
                               const render::Camera& camera, int64_t budget);

}  // namespace voltree::tools
