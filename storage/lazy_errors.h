// The multiresolution errors of ErrorModel::compute, computed only for the nodes that are
// asked for (issue 21): a transfer-function edit rebuilds the global tables F and D and
// forgets; a node's error is computed when the LOD refinement first looks at it. The
// values are exactly those of the eager pass (the same sums in the same order), so a cut
// selected from them is the eager cut, node for node.
//
// Eqn 1 needs the maximum over a node's subtree, e(b_i) = Σ_j e_ij + max_j e(b_j), and the
// normaliser is the root's e, the largest of all. Both are found by branch and bound over
// the subtree: each child's e is bounded from above, children are visited in decreasing
// bound, and a child whose bound does not exceed the largest e found so far is skipped
// (its e cannot be the maximum). The bound of a node c is
//     U(c) = C + K(range(c)) · Σ_b s_b · X_b(c)
// where range(c) is the quantised value range of c's subtree (ErrorModel::subtree_min/max:
// every value of a brick of the subtree, so every level of every table of every pair
// below c, the parents' interpolated values and the means included), s_b the TF's largest
// colour step D(k, k+1) in bucket b of 16 levels, and X_b(c) Eqn 1 over a TF-independent
// per-pair count w_b, computed once per store and metric. ΔE is a distance, so
// D(x, y) ≤ Σ_{x ≤ k < y} D(k, k+1) ≤ Σ_b s_b · (steps of [x, y) in bucket b), hence
//   image-de  e_ij = Σ C(x,y) D(x,y) / N        ≤ Σ_b s_b w_b,  w_b = Σ C · steps_b(x, y) / N
//   image-cd  e_ij = Σ C D/(N−1) · lum · con     ≤ lum⁺ con⁺ Σ_b s_b w_b,  w_b with /(N−1)
//   image     e_ij = σ̃_ij · lum · con ≤ lum · (σ̃_i² + σ̃_j²)/2 (Cauchy–Schwarz: σ̃_ij ≤ σ̃_i σ̃_j,
//             and g·con is largest at g = σ̃_i σ̃_j = their mean) ≤ lum⁺ · D⁺/2 · Σ_b s_b w_b,
//             w_b = Σ C · (steps_b(x, q(m_i)) + steps_b(y, q(m_j))) / (N−1)   (as d² ≤ D⁺ d)
//   mse, snrmse   the stored pair errors themselves (TF-independent)
// with, over the levels of the range: lum⁺ = (2 M⁺² + C1)/(2 M⁻² + C1) (M± the largest and
// smallest |F|; also ≤ 1 + (G(c)·s⁺)²/C1, G the largest gap between a parent's and a child's
// quantised mean below c and s⁺ the largest step in the range), D⁺ = max D and con⁺ = 1 + 4 D⁺²/C2 (every σ̃² ≤ D⁺² N/(N−1) ≤ 2 D⁺²). A TF
// constant in colour over a subtree's levels gives 0: the subtree is never visited.
// Bounds carry a relative margin of 1e-6 against rounding, far above the error of the sums.
//
// Memory: the quantised range, the largest mean gap and X of mse and snrmse are the model's
// per-node summary (SummaryEntry, storage/node_summary.h: mapped from the store's file, or
// built by ErrorModel's record pass); held here per node of the store, once per image error
// used, its X (64 bytes: the bound of a node the refinement has not reached must be known
// without reading its subtree's tables, which is what the branch and bound avoids; built
// by one pass over every correspondence table at first use); the children come from the
// model's ids (ErrorModel::children); per TF: 4 tables of 256×256; per computed node: an
// entry of a hash map. When the TF is set before an image error's first use, X's pass over
// the tables also computes that TF's pair errors (8 bytes a node, shared by copies, until
// the TF or the metric changes): the first evaluation of that TF reads no table again.
// With the store's tables file (storage/tables_file.h) the image metric's X is the file's:
// no pass, nothing held per node. Once the bounds prune little (an evaluation reached a
// quarter of the inner nodes it could), each TF's evaluation first computes the pair errors
// it may need on the cores (pairs_ahead(): 8 bytes a node, like the pass's, until the TF or
// the metric changes).
// Not thread-safe (one per selector); distinct objects over one model may compute on
// different threads (the model's cache is locked).
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <unordered_map>
#include <vector>

#include "storage/errors.h"

namespace voltree {

class LazyErrors {
 public:
  // REQUIRES: `model` outlives this object.
  explicit LazyErrors(const ErrorModel& model);
  // A copy computes on from where this one is, on its own (a TF edit in the background:
  // render/frame.h); the image errors' X, built once, is shared, not copied.
  LazyErrors(const LazyErrors&) = default;
  LazyErrors& operator=(const LazyErrors&) = default;

  // While *flag is true, the work stops soon (the next node evaluated, the next table of
  // X's pass) and what this object returns is meaningless: a cancelled object is thrown
  // away. Null (the default): never. The flag is read from the thread that computes.
  void set_cancel(const std::atomic<bool>* flag) { cancel_ = flag; }
  // The bounds' pass at an image error's first use reads every table (minutes at millions
  // of nodes): it reports (nodes passed, node count) to `progress` about every 4096 nodes,
  // from one of its threads at a time, and once with both equal when it is done. Null (the
  // default): nothing reported.
  using PassProgress = std::function<void(int64_t done, int64_t total)>;
  void set_pass_progress(PassProgress progress) { progress_ = std::move(progress); }
  bool cancelled() const { return cancel_ != nullptr && cancel_->load(std::memory_order_relaxed); }

  // A new TF (or the first): F, and for an image error D and the range tables. A node's error is kept when the
  // edit changed the colour of no level of its subtree's range (then none of the tables
  // below it meets a changed entry: its Eqn 1 is the same arithmetic on the same numbers);
  // the others are forgotten. Dragging one control point changes the levels between its
  // neighbours only, so an edit recomputes the subtrees whose values reach them.
  void set_transfer_function(const TfTables& tf);
  // The metric of error(); forgets when it changes. An image metric's X is built on first
  // use (one pass over the correspondence tables, once per store and metric).
  void set_metric(ErrorMetric metric);
  ErrorMetric metric() const { return metric_; }

  // NodeErrors::error[i] of ErrorModel::compute(tf, metric), bit for bit.
  double error(int64_t i);
  // NodeErrors::raw_error[i] and normaliser.
  double raw_error(int64_t i);
  double normaliser();
  // NodeErrors::emission, histogram_emission, histogram_opacity (need only the TF).
  double emission(int64_t i) const;
  double histogram_emission(int64_t i) const;
  double histogram_opacity(int64_t i) const;

  const ErrorModel& model() const { return *model_; }

  // Writes the store's tables file (storage/tables_file.h, `voltree summarize --tables`):
  // every node's decoded tables, and X of the image metric (kImage), so that a viewer of
  // that metric over the file reads no table from the store and makes no pass over them.
  // On `threads` threads; `progress` as ErrorModel::WriteTablesFile's. The file is then read
  // back and every chunk checked, as a viewer would.
  static Status WriteTablesFile(const Store& store, int threads,
                                const std::function<void(int64_t, int64_t)>& progress = nullptr);

  // The children of the nodes evaluated so far whose pair errors came from the bounds' pass
  // (so their tables were not read through the model's cache), in index order: what the
  // evaluation read before the pass computed them, which a viewer reads into the cache in
  // the background for the next TF (render/frame.h). Empty when none did.
  std::vector<int32_t> tables_the_pass_spared() const;

  // Work since the last TF or metric change: nodes whose Eqn 1 was evaluated, pair errors
  // computed from the tables (not those taken from the bounds' pass).
  int64_t nodes_evaluated() const { return nodes_evaluated_; }
  int64_t pairs_computed() const { return pairs_computed_; }
  // Pair errors computed ahead, on the cores, before the evaluation of this TF (0: none).
  // When the last evaluation of the metric reached a quarter or more of the inner nodes it
  // could (the bounds pruned little: the image errors at scale), the next one first
  // computes, on ErrorModel::PassThreads() threads, the pair errors of every child of an
  // inner node it may reach; the search then sums them. The same values; sooner on several
  // cores, with some work for nodes the search skips.
  int64_t pairs_ahead() const { return pairs_ahead_; }
  // Whether computing ahead is allowed (default: yes; the bench compares both).
  void set_pairs_ahead_allowed(bool allowed) { ahead_allowed_ = allowed; }
  // Bytes held: the per-store arrays, the per-TF tables (the pass's pair errors included)
  // and the computed nodes.
  int64_t memory_bytes() const;

 private:
  void forget();
  // Forgets the nodes whose range meets a level whose F, |F| or α changed.
  void forget_changed(const ColourTables& before);
  void build_bounds(ErrorMetric metric);
  // x of one pair (its row of kBuckets, added to), and X from every pair's x.
  static void bound_row(ErrorMetric metric, int parent_mean, int mean, const ErrorModel::NodeView& v, double* row);
  static std::shared_ptr<std::vector<float>> aggregate_bounds(const ErrorModel& m, const std::vector<double>& x);
  void build_image_tables();  // D, the range tables and the bucket steps from F
  double pair_error(int32_t child) const;  // e_ij of the child with its parent, as compute()
  // The same for an image error, from the child's tables.
  double pair_error_from(int32_t child, const ErrorModel::NodeView& v) const;
  double bound(int32_t node) const;        // U(node) >= raw_error(node)
  double tf_factor(int32_t node) const;  // K over the node's subtree
  double evaluate(int32_t node);           // Eqn 1, by branch and bound
  void compute_pairs_ahead();               // see pairs_ahead()
  int64_t reachable_inner();                // inner nodes whose range is more than one level

  const ErrorModel* model_;
  // Level steps k -> k+1 in buckets of kBucketLevels: the image bounds count, per bucket,
  // the steps their tables' level pairs cross.
  static constexpr int kBucketLevels = 16, kBuckets = 256 / kBucketLevels;
  std::array<double, kBuckets> bucket_step_{};  // per TF: the largest step D(k, k+1) in the bucket
  // X of the image errors (rounded up), null until used: kBuckets per node (mse and
  // snrmse: the summary's SummaryEntry::x_mse, x_snrmse). Built by the pass (owned, shared by
  // copies) or the mapped tables file's (the model's map holds it).
  struct BoundX {
    std::shared_ptr<const std::vector<float>> owned;
    const float* data = nullptr;
  };
  std::vector<BoundX> bound_x_;
  std::array<bool, kErrorMetricCount> bounds_failed_{};  // the store failed while X was built
  ErrorMetric metric_ = ErrorMetric::kImage;
  ColourTables tables_;
  bool have_tf_ = false;
  bool image_tables_ = false;  // D and the bound tables are of the current F
  // Over [a, b] (index a * 256 + b, a <= b): max D, min and max |F|.
  std::vector<double> d_max_, m_min_, m_max_;
  std::unordered_map<int32_t, double> raw_;
  // The pair errors of this TF and metric that the bounds' pass computed (NaN where it read
  // no table), until the TF or the metric changes; shared by copies.
  std::shared_ptr<const std::vector<double>> pass_pairs_;
  double normaliser_ = -1;  // < 0: not yet computed
  bool pairs_from_pass_ = false;  // pass_pairs_ is the bounds' pass's (else computed ahead)
  bool ahead_ = false;            // the next evaluation computes its pairs ahead
  bool ahead_allowed_ = true;
  int64_t reachable_inner_ = -1, pairs_ahead_ = 0;
  int64_t nodes_evaluated_ = 0, pairs_computed_ = 0;
  const std::atomic<bool>* cancel_ = nullptr;
  PassProgress progress_;
};

}  // namespace voltree
