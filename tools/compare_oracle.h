// The offline oracle of `voltree compare` (issue 14): how far any importance metric could
// go. From the root, step by step, it refines the node of the cut whose refinement removes
// the most rendered pixels with ΔE >= 6 against the full-resolution reference, per block
// the refinement adds (every candidate is rendered: it knows the answer a metric must
// guess). Ties (no candidate removes a pixel) fall back to the screen-space order. Every
// step renders every candidate of the cut afresh (about cut size / 7 images per step: use
// small images). Like the LOD's, its refinements form one order, so the cut for a budget
// is the longest prefix that fits and cuts are nested. Greedy, so a lower bound on the
// headroom, not the optimum.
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
// The gain of a refinement: kPixels, the pixels at ΔE >= 6 it removes; kPixelsPerBlock, the
// same per block it adds; kMeanDePerBlock, the drop of the mean ΔE per block it adds (the
// pixel count alone is noisy: one refinement rarely moves a pixel across 6).
enum class OracleGain { kPixels, kPixelsPerBlock, kMeanDePerBlock };
Result<OracleRun> run_oracle(render::FramePipeline& pipeline, const render::LodSelector& selector,
                             const render::FrameRequest& request, const render::Image& reference,
                             int64_t max_blocks, double stop_pct, OracleGain gain);

// The oracle importance (a per-node truth any importance metric could at best rank by): for
// every node that costs a block and has children, the image with that node alone coarse
// (every other visible leaf at full resolution) against the reference. importance: its %
// of pixels at ΔE >= 6; tie: its mean ΔE. Refined through LodSelector::select_by, the
// queue of every metric, so cuts are nested. One render per such node.
struct OracleImportance {
  std::vector<double> importance, tie;  // dense index; 0 for leaves, empty and outside nodes
  int64_t renders = 0;
};
Result<OracleImportance> measure_oracle_importance(render::FramePipeline& pipeline,
                                                   const render::LodSelector& selector,
                                                   const render::FrameRequest& request,
                                                   const render::Image& reference);

// The greedy oracle's cut for `budget` blocks (0: the whole run), front to back for `camera`.
std::vector<NodeId> oracle_cut(const OracleRun& run, const render::LodSelector& selector,
                               const render::Camera& camera, int64_t budget);

}  // namespace voltree::tools
