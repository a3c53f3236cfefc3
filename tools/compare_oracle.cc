#include "tools/compare_oracle.h"

#include <algorithm>

#include "render/image_metrics.h"
#include "render/visibility_order.h"

namespace voltree::tools {
namespace {

// The nodes of the cut that cost a block: in the frustum and not empty under the TF.
struct Tree {
  const render::LodSelector& s;
  const std::vector<uint8_t>& inside;
  bool costly(int32_t i) const { return inside[i] && !s.is_empty(i); }
  bool refinable(int32_t i) const { return s.has_children(i); }
};

std::vector<NodeId> front_to_back_nodes(const render::LodSelector& s, const std::vector<uint8_t>& in_cut,
                                        const render::Camera& camera) {
  std::vector<NodeId> nodes;
  for (int64_t i = 0; i < s.node_count(); ++i) {
    if (in_cut[i]) nodes.push_back(s.node(i));
  }
  const Vec3 sp = s.spacing();
  const Vec3 eye{camera.eye().x / sp.x, camera.eye().y / sp.y, camera.eye().z / sp.z};
  std::vector<NodeId> out;
  out.reserve(nodes.size());
  for (size_t k : render::front_to_back(s.layout(), nodes, eye)) out.push_back(nodes[k]);
  return out;
}

// ΔE of the image of an explicit cut (front to back) against the reference.
Result<render::DeltaEStats> delta_e_of_cut(render::FramePipeline& pipeline,
                                           const render::LodSelector& selector,
                                           const render::FrameRequest& request,
                                           const render::Image& reference,
                                           const std::vector<uint8_t>& cut,
                                           const render::Camera& camera) {
  const std::vector<NodeId> nodes = front_to_back_nodes(selector, cut, camera);
  render::FrameRequest rq = request;
  rq.cut = &nodes;
  RETURN_IF_ERROR(pipeline.render(rq).status());
  ASSIGN_OR_RETURN(render::Image image, pipeline.read_image());
  return render::delta_e(reference, image);
}

// Replaces node i of the cut by its costly children; returns the change in blocks.
int64_t refine(const Tree& t, int32_t i, std::vector<uint8_t>* in_cut) {
  (*in_cut)[i] = 0;
  int64_t added = -1;
  int32_t kids[8];
  const int k = t.s.children(i, kids);
  for (const int32_t* c = kids; c != kids + k; ++c) {
    if (t.costly(*c)) {
      (*in_cut)[*c] = 1;
      ++added;
    }
  }
  return added;
}

}  // namespace

Result<OracleRun> run_oracle(render::FramePipeline& pipeline, const render::LodSelector& selector,
                             const render::FrameRequest& request, const render::Image& reference,
                             int64_t max_blocks, double stop_pct, OracleGain gain_kind) {
  const render::Camera camera = pipeline.geometry().camera(request.view, request.width, request.height);
  std::vector<double> screen, tie;
  std::vector<uint8_t> inside;
  selector.prioritise(camera, render::LodMetric::kScreen, nullptr, &screen, &tie, &inside);
  const Tree tree{selector, inside};
  OracleRun run;
  std::vector<uint8_t> in_cut(selector.node_count(), 0);
  if (selector.node_count() == 0 || !tree.costly(0)) return run;
  in_cut[0] = 1;
  run.root_blocks = 1;

  auto measure = [&](const std::vector<uint8_t>& cut) -> Result<render::DeltaEStats> {
    ++run.renders;
    return delta_e_of_cut(pipeline, selector, request, reference, cut, camera);
  };
  ASSIGN_OR_RETURN(render::DeltaEStats now, measure(in_cut));
  double current = now.pct_ge_6, current_mean = now.mean;
  run.root_pct_ge_6 = current;
  int64_t blocks = 1;

  // Every step measures every refinable node of the cut afresh (gains are not additive: a
  // pixel is right only once every block along its ray is fine enough, so a gain measured
  // earlier says little after the next refinement).
  struct Candidate {
    double gain = -1e300, tie = 0;
    int32_t node = -1;
    int64_t added = 0;
    double pct = 0, mean = 0;
    bool better_than(const Candidate& o) const {
      if (gain != o.gain) return gain > o.gain;
      if (tie != o.tie) return tie > o.tie;
      return node < o.node;
    }
  };
  while (current > stop_pct) {
    Candidate best;
    for (int32_t i = 0; i < static_cast<int32_t>(selector.node_count()); ++i) {
      if (!in_cut[i] || !tree.refinable(i)) continue;
      std::vector<uint8_t> trial = in_cut;
      const int64_t added = refine(tree, i, &trial);
      if (blocks + added > max_blocks) continue;
      ASSIGN_OR_RETURN(render::DeltaEStats d, measure(trial));
      const double per = gain_kind == OracleGain::kPixels ? 1.0 : static_cast<double>(std::max<int64_t>(added, 1));
      const double drop = gain_kind == OracleGain::kMeanDePerBlock ? current_mean - d.mean : current - d.pct_ge_6;
      const Candidate c{drop / per, screen[i], i, added, d.pct_ge_6, d.mean};
      if (best.node < 0 || c.better_than(best)) best = c;
    }
    if (best.node < 0) break;
    refine(tree, best.node, &in_cut);
    blocks += best.added;
    current = best.pct;
    current_mean = best.mean;
    run.refined.push_back(best.node);
    run.blocks.push_back(blocks);
    run.pct_ge_6.push_back(current);
  }
  return run;
}

Result<OracleImportance> measure_oracle_importance(render::FramePipeline& pipeline,
                                                   const render::LodSelector& selector,
                                                   const render::FrameRequest& request,
                                                   const render::Image& reference) {
  const render::Camera camera = pipeline.geometry().camera(request.view, request.width, request.height);
  std::vector<double> screen;
  std::vector<uint8_t> inside;
  selector.prioritise(camera, render::LodMetric::kScreen, nullptr, &screen, nullptr, &inside);
  const Tree tree{selector, inside};
  const int64_t n = selector.node_count();
  OracleImportance out;
  out.importance.assign(n, 0);
  out.tie.assign(n, 0);
  // The full-resolution cut: every costly leaf under costly ancestors.
  std::vector<uint8_t> full(n, 0);
  std::vector<int32_t> stack;
  if (n > 0 && tree.costly(0)) stack.push_back(0);
  while (!stack.empty()) {
    const int32_t i = stack.back();
    stack.pop_back();
    if (!tree.refinable(i)) full[i] = 1;
    int32_t kids[8];
    const int k = selector.children(i, kids);
    for (const int32_t* c = kids; c != kids + k; ++c) {
      if (tree.costly(*c)) stack.push_back(*c);
    }
  }
  for (int32_t i = 0; i < static_cast<int32_t>(n); ++i) {
    if (!tree.costly(i) || !tree.refinable(i)) continue;
    // Node i alone coarse: its subtree's leaves out, i in.
    std::vector<uint8_t> cut = full;
    stack.assign(1, i);
    while (!stack.empty()) {
      const int32_t k = stack.back();
      stack.pop_back();
      cut[k] = 0;
      int32_t kids[8];
      const int m = selector.children(k, kids);
      stack.insert(stack.end(), kids, kids + m);
    }
    cut[i] = 1;
    ASSIGN_OR_RETURN(render::DeltaEStats d,
                     delta_e_of_cut(pipeline, selector, request, reference, cut, camera));
    ++out.renders;
    out.importance[i] = d.pct_ge_6;
    out.tie[i] = d.mean;
  }
  return out;
}

std::vector<NodeId> oracle_cut(const OracleRun& run, const render::LodSelector& selector,
                               const render::Camera& camera, int64_t budget) {
  std::vector<double> screen;
  std::vector<uint8_t> inside;
  selector.prioritise(camera, render::LodMetric::kScreen, nullptr, &screen, nullptr, &inside);
  const Tree tree{selector, inside};
  std::vector<uint8_t> in_cut(selector.node_count(), 0);
  if (run.root_blocks == 0) return {};
  in_cut[0] = 1;
  for (size_t k = 0; k < run.refined.size(); ++k) {
    if (budget > 0 && run.blocks[k] > budget) break;
    refine(tree, run.refined[k], &in_cut);
  }
  return front_to_back_nodes(selector, in_cut, camera);
}

}  // namespace voltree::tools
