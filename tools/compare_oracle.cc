#include "tools/compare_oracle.h"

#include <queue>

#include "render/image_metrics.h"
#include "render/visibility_order.h"

namespace voltree::tools {
namespace {

// The nodes of the cut that cost a block: in the frustum and not empty under the TF.
struct Tree {
  const render::LodSelector& s;
  const std::vector<uint8_t>& inside;
  bool costly(int32_t i) const { return inside[i] && !s.is_empty(i); }
  bool refinable(int32_t i) const {
    return s.children_begin(i) != s.children_end(i);
  }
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

// Replaces node i of the cut by its costly children; returns the change in blocks.
int64_t refine(const Tree& t, int32_t i, std::vector<uint8_t>* in_cut) {
  (*in_cut)[i] = 0;
  int64_t added = -1;
  for (const int32_t* c = t.s.children_begin(i); c != t.s.children_end(i); ++c) {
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
                             int64_t max_blocks, double stop_pct, bool per_block) {
  const render::Camera camera = render::Camera::Orbit(request.view, pipeline.geometry().extent(),
                                                      request.width, request.height);
  std::vector<double> screen, tie;
  std::vector<uint8_t> inside;
  selector.prioritise(camera, render::LodMetric::kScreen, nullptr, &screen, &tie, &inside);
  const Tree tree{selector, inside};
  OracleRun run;
  std::vector<uint8_t> in_cut(selector.node_count(), 0);
  if (selector.node_count() == 0 || !tree.costly(0)) return run;
  in_cut[0] = 1;
  run.root_blocks = 1;

  auto measure = [&](const std::vector<uint8_t>& cut) -> Result<double> {
    const std::vector<NodeId> nodes = front_to_back_nodes(selector, cut, camera);
    render::FrameRequest rq = request;
    rq.cut = &nodes;
    ASSIGN_OR_RETURN(render::FrameReport report, pipeline.render(rq));
    (void)report;
    ASSIGN_OR_RETURN(render::Image image, pipeline.read_image());
    ASSIGN_OR_RETURN(render::DeltaEStats d, render::delta_e(reference, image));
    ++run.renders;
    return d.pct_ge_6;
  };
  ASSIGN_OR_RETURN(double current, measure(in_cut));
  run.root_pct_ge_6 = current;
  int64_t blocks = 1;

  struct Candidate {
    double gain, tie;
    int32_t node;
    int64_t step;  // the refinement count its gain was measured at
    double pct;    // the cut's % after refining it, as measured then
    bool operator<(const Candidate& o) const {
      if (gain != o.gain) return gain < o.gain;
      if (tie != o.tie) return tie < o.tie;
      return node > o.node;
    }
  };
  std::priority_queue<Candidate> queue;
  int64_t step = 0;
  auto evaluate = [&](int32_t i) -> Result<Candidate> {
    std::vector<uint8_t> trial = in_cut;
    const int64_t added = refine(tree, i, &trial);
    ASSIGN_OR_RETURN(double pct, measure(trial));
    const double per = per_block ? static_cast<double>(std::max<int64_t>(added, 1)) : 1.0;
    return Candidate{(current - pct) / per, screen[i], i, step, pct};
  };
  auto push_children_of = [&](int32_t i) -> Status {
    for (const int32_t* c = selector.children_begin(i); c != selector.children_end(i); ++c) {
      if (tree.costly(*c) && tree.refinable(*c)) {
        ASSIGN_OR_RETURN(Candidate cand, evaluate(*c));
        queue.push(cand);
      }
    }
    return Status::Ok();
  };
  if (tree.refinable(0)) {
    ASSIGN_OR_RETURN(Candidate root, evaluate(0));
    queue.push(root);
  }
  while (!queue.empty() && current > stop_pct) {
    Candidate top = queue.top();
    queue.pop();
    if (top.step != step) {
      ASSIGN_OR_RETURN(top, evaluate(top.node));
      if (!queue.empty() && top < queue.top()) {  // another candidate is now ahead
        queue.push(top);
        continue;
      }
    }
    std::vector<uint8_t> next = in_cut;
    const int64_t added = refine(tree, top.node, &next);
    if (blocks + added > max_blocks) break;
    in_cut = std::move(next);
    blocks += added;
    current = top.pct;
    ++step;
    run.refined.push_back(top.node);
    run.blocks.push_back(blocks);
    run.pct_ge_6.push_back(current);
    RETURN_IF_ERROR(push_children_of(top.node));
  }
  return run;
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
