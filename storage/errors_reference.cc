#include "storage/errors_reference.h"

#include <algorithm>
#include <chrono>
#include <unordered_map>

#include "storage/colour.h"
#include "storage/reconstruct.h"
#include "storage/summary_tables.h"
#include "storage/voxel.h"

namespace voltree {
namespace {

using Clock = std::chrono::steady_clock;
double since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

// One depth-first walk of the tree; keeps one reconstructed block per depth.
class Walk {
 public:
  Walk(const Store& store, const TransferFunction& tf, ErrorMetric metric,
       const ErrorOptions& options, ReferenceErrors* out)
      : store_(store), layout_(store.layout()), rec_(store), tf_(TfTables::Build(tf)), metric_(metric),
        options_(options), q_(store.meta().quantizer), dtype_(store.meta().dtype), out_(out) {
    blocks_.resize(layout_.levels());
    for (auto& b : blocks_) b.resize(rec_.block_bytes());
  }

  Status run() {
    const NodeId root = layout_.root();
    auto t0 = Clock::now();
    RETURN_IF_ERROR(rec_.from_parent(root, nullptr, blocks_[0].data()));
    out_->reconstruct_seconds += since(t0);
    ASSIGN_OR_RETURN(NodeRecord r, store_.node(root));
    ReferenceNode& n = nodes_[root];
    n.id = root;
    n.mean = mean_of(root, blocks_[0].data());
    n.emission = luv_magnitude(colour(q_.quantize(r.mean)));
    double e = 0;
    RETURN_IF_ERROR(visit(root, r, 0, &e));
    return Status::Ok();
  }

  std::unordered_map<NodeId, ReferenceNode>& nodes() { return nodes_; }

 private:
  // The colour of a quantised level, computed afresh (no ΔE table): Eqn 9's f(c(x)α(x)),
  // with the TF sampled as everywhere else (TfTables::sample, the renderer's lookup).
  Luv colour(int level) const { return opacity_weighted_luv(tf_.sample(q_.level_value(level))); }

  // The valid voxels of a node's block (with apron), x fastest, as doubles.
  void values(NodeId n, const void* block, std::vector<double>* out) const {
    const Dims3 b = layout_.block(), vn = layout_.valid_tile(n).size();
    out->resize(static_cast<size_t>(vn.count()));
    dispatch_dtype(dtype_, [&](auto tag) {
      using T = decltype(tag);
      const T* v = static_cast<const T*>(block);
      size_t k = 0;
      for (int64_t z = 0; z < vn.z; ++z)
        for (int64_t y = 0; y < vn.y; ++y)
          for (int64_t x = 0; x < vn.x; ++x) (*out)[k++] = to_double(v[apron_index(b, x, y, z)]);
    });
  }

  double mean_of(NodeId n, const void* block) {
    values(n, block, &child_);
    double s = 0;
    for (double v : child_) s += v;
    return child_.empty() ? 0 : s / static_cast<double>(child_.size());
  }

  // Computes e(n) by Eqn 1, recording every child's pair terms on the way.
  Status visit(NodeId n, const NodeRecord& rn, int depth, double* e) {
    NodeId kids[8];
    const int k = layout_.children(n, kids);
    if (k == 0) {
      *e = options_.leaf_error;
      nodes_[n].raw_error = *e;
      return Status::Ok();
    }
    const void* parent = blocks_[depth].data();
    void* block = blocks_[depth + 1].data();
    double sum = 0, mx = 0;
    for (int i = 0; i < k; ++i) {
      const NodeId c = kids[i];
      auto t0 = Clock::now();
      RETURN_IF_ERROR(rec_.from_parent(c, parent, block));
      interpolate_parent(layout_, c, dtype_, parent, &interp_);
      values(c, block, &child_);
      out_->reconstruct_seconds += since(t0);
      ASSIGN_OR_RETURN(NodeRecord rc, store_.node(c));
      if (interp_.size() != child_.size() || child_.empty())
        return Status::Internal(c.ToString() + ": interpolation size mismatch");

      t0 = Clock::now();
      ReferenceNode& node = nodes_[c];
      node.id = c;
      pair(rn, rc, &node);
      out_->voxel_seconds += since(t0);
      out_->voxels += child_.size();
      ++out_->pairs;

      double ec = 0;
      RETURN_IF_ERROR(visit(c, rc, depth + 1, &ec));
      sum += nodes_[c].pair_error;
      mx = std::max(mx, ec);
    }
    *e = sum + mx;
    nodes_[n].raw_error = *e;
    return Status::Ok();
  }

  // Eqns 6-10 (and the data-space errors) voxel by voxel for one pair.
  void pair(const NodeRecord& rp, const NodeRecord& rc, ReferenceNode* node) const {
    const size_t n = child_.size();
    double sum = 0, sum2 = 0, se = 0;
    for (size_t k = 0; k < n; ++k) {
      const double c = child_[k], p = interp_[k];
      sum += c;
      sum2 += c * c;
      se += (c - p) * (c - p);
    }
    const double count = static_cast<double>(n);
    node->mean = sum / count;
    node->mse = se / count;
    node->snrmse = node->mse / (std::max(0.0, sum2 / count - node->mean * node->mean) + 1.0);

    const Luv mi = colour(q_.quantize(rp.mean)), mj = colour(q_.quantize(rc.mean));
    node->emission = luv_magnitude(mj);
    if (!is_image_metric(metric_)) {
      node->pair_error = metric_ == ErrorMetric::kMse ? node->mse : node->snrmse;
      return;
    }
    double cov = 0, var_i = 0, var_j = 0;
    for (size_t k = 0; k < n; ++k) {
      const Luv ci = colour(q_.quantize(interp_[k])), cj = colour(q_.quantize(child_[k]));
      const double di = delta_e(ci, mi), dj = delta_e(cj, mj);
      // kImage: Eqn 7's product of the distances from the means; kImageCd, kImageDe: the
      // distance between the interpolated parent and the child at the voxel.
      cov += metric_ == ErrorMetric::kImage ? di * dj : delta_e(ci, cj);
      var_i += di * di;
      var_j += dj * dj;
    }
    if (metric_ == ErrorMetric::kImageDe) {
      node->pair_error = node->covariance = cov / count;
      node->luminance = node->contrast = 1;
      return;
    }
    const auto t = ErrorModel::image_pair_error(cov, var_i, var_j, n, luv_magnitude(mi),
                                                luv_magnitude(mj), options_);
    node->pair_error = t.error;
    node->covariance = t.covariance;
    node->luminance = t.luminance;
    node->contrast = t.contrast;
  }

  const Store& store_;
  const Layout& layout_;
  Reconstructor rec_;
  const TfTables tf_;
  ErrorMetric metric_;
  ErrorOptions options_;
  const Quantizer& q_;
  DataType dtype_;
  ReferenceErrors* out_;
  std::vector<std::vector<char>> blocks_;  // one per depth
  std::vector<double> interp_, child_;
  std::unordered_map<NodeId, ReferenceNode> nodes_;
};

}  // namespace

const ReferenceNode* ReferenceErrors::find(NodeId id) const {
  auto it = std::lower_bound(nodes.begin(), nodes.end(), id,
                             [](const ReferenceNode& n, NodeId v) { return n.id < v; });
  return it != nodes.end() && it->id == id ? &*it : nullptr;
}

Result<ReferenceErrors> reference_errors(const Store& store, const TransferFunction& tf,
                                         ErrorMetric metric, const ErrorOptions& options) {
  ReferenceErrors out;
  Walk walk(store, tf, metric, options, &out);
  RETURN_IF_ERROR(walk.run().WithContext(store.path()));
  out.nodes.reserve(walk.nodes().size());
  for (auto& [id, n] : walk.nodes()) out.nodes.push_back(n);
  std::sort(out.nodes.begin(), out.nodes.end(),
            [](const ReferenceNode& a, const ReferenceNode& b) { return a.id < b.id; });
  double top = 0;
  for (const auto& n : out.nodes) top = std::max(top, n.raw_error);
  out.normaliser = top > 0 ? top : 1.0;
  for (auto& n : out.nodes) n.error = n.raw_error / out.normaliser;
  return out;
}

}  // namespace voltree
