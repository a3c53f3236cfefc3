#include "storage/lazy_errors.h"

#include "storage/parallel.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <mutex>
#include <thread>

namespace voltree {

namespace {

// x rounded up to a float: the stored X never falls below the bound it represents.
float round_up(double x) { return round_up_to_float(x); }

// 1/(N−1) of Eqns 7-8 as image_pair_error divides (a one-voxel child by 1).
double pair_denominator(uint64_t voxels) { return voxels > 1 ? static_cast<double>(voxels - 1) : 1.0; }

int metric_slot(ErrorMetric m) { return static_cast<int>(m); }

// The threads of the bounds' pass over every table (each node's row is its own):
// ErrorModel::PassThreads. It runs once per store and metric, in the viewer's background
// job (render/frame.cc), whose drawing thread mostly waits meanwhile.
int pass_threads() { return ErrorModel::PassThreads(); }

}  // namespace

// The quantised subtree ranges, the mean gaps and the data-space X are the summary's
// (SummaryBuilder::finish): nothing per node is built here.
LazyErrors::LazyErrors(const ErrorModel& model) : model_(&model), bound_x_(kErrorMetricCount) {}

void LazyErrors::forget() {
  raw_.clear();
  pass_pairs_.reset();
  normaliser_ = -1;
  nodes_evaluated_ = pairs_computed_ = pairs_ahead_ = 0;
  ahead_ = false;  // learned again for this metric
}

void LazyErrors::forget_changed(const ColourTables& before) {
  if (metric_ == ErrorMetric::kMse || metric_ == ErrorMetric::kSnrmse) return;  // no TF in them
  // changed[x + 1] - changed[a]: how many levels of [a, x] changed.
  int changed[257] = {0};
  for (int x = 0; x < 256; ++x) {
    const Luv& f0 = before.f[x];
    const Luv& f1 = tables_.f[x];
    const bool same = f0.l == f1.l && f0.u == f1.u && f0.v == f1.v && before.magnitude[x] == tables_.magnitude[x] &&
                      before.opacity[x] == tables_.opacity[x];
    changed[x + 1] = changed[x] + (same ? 0 : 1);
  }
  if (changed[256] == 0) return;  // the same colours: every error stands
  pass_pairs_.reset();  // of the TF before
  pairs_ahead_ = 0;
  for (auto it = raw_.begin(); it != raw_.end();) {
    const SummaryEntry& e = model_->summary(it->first);
    if (changed[e.range_hi + 1] - changed[e.range_lo] != 0)
      it = raw_.erase(it);
    else
      ++it;
  }
  normaliser_ = -1;
  nodes_evaluated_ = pairs_computed_ = 0;
}

void LazyErrors::set_transfer_function(const TfTables& tf) {
  const bool keep = have_tf_;
  ColourTables before;
  if (keep) {
    before.f = tables_.f;
    before.magnitude = tables_.magnitude;
    before.opacity = tables_.opacity;
  }
  // F as ColourTables::build makes it; D and the bound tables only for an image error (the
  // data-space errors and the emission need F alone).
  const Quantizer& q = model_->quantizer_;
  for (int x = 0; x < 256; ++x) {
    const Rgba c = tf.sample(q.level_value(x));
    tables_.f[x] = opacity_weighted_luv(c);
    tables_.opacity[x] = c.a;
    tables_.magnitude[x] = luv_magnitude(tables_.f[x]);
  }
  have_tf_ = true;
  image_tables_ = false;
  model_->begin_pass();
  if (is_image_metric(metric_)) build_image_tables();
  nodes_evaluated_ = pairs_computed_ = 0;
  if (keep)
    forget_changed(before);
  else
    forget();
}

void LazyErrors::build_image_tables() {
  // D as ColourTables::build makes it.
  std::vector<double>& d = tables_.d;
  d.resize(256 * 256);
  for (int x = 0; x < 256; ++x) {
    d[x * 256 + x] = 0;
    for (int y = x + 1; y < 256; ++y) d[x * 256 + y] = d[y * 256 + x] = delta_e(tables_.f[x], tables_.f[y]);
  }
  d_max_.assign(256 * 256, 0);
  m_min_.assign(256 * 256, 0);
  m_max_.assign(256 * 256, 0);
  for (int a = 0; a < 256; ++a) m_min_[a * 256 + a] = m_max_[a * 256 + a] = tables_.magnitude[a];
  // Each range [a, b] from its two sub-ranges one level shorter and the pair (a, b).
  for (int len = 1; len < 256; ++len) {
    for (int a = 0; a + len < 256; ++a) {
      const int b = a + len, k = a * 256 + b, left = a * 256 + (b - 1), down = (a + 1) * 256 + b;
      d_max_[k] = std::max({d_max_[left], d_max_[down], d[a * 256 + b]});
      m_min_[k] = std::min(m_min_[left], m_min_[down]);
      m_max_[k] = std::max(m_max_[left], m_max_[down]);
    }
  }
  // The largest colour step between neighbouring levels in each bucket: ΔE is a distance,
  // so D(x, y) is at most the sum of the steps between x and y.
  for (int b = 0; b < kBuckets; ++b) {
    double step = 0;
    for (int x = b * kBucketLevels; x < std::min(255, (b + 1) * kBucketLevels); ++x) step = std::max(step, d[x * 256 + x + 1]);
    bucket_step_[b] = step;
  }
  image_tables_ = true;
}

void LazyErrors::set_metric(ErrorMetric metric) {
  if (metric != metric_) {
    forget();
    model_->begin_pass();
  }
  metric_ = metric;
  if (have_tf_ && is_image_metric(metric) && !image_tables_) build_image_tables();
  if (is_image_metric(metric) && !bound_x_[metric_slot(metric)].data) {
    // The store's tables file may hold them (summarize --tables): no pass then.
    if (const float* stored = model_->stored_bounds(metric, kBuckets)) {
      bound_x_[metric_slot(metric)] = BoundX{nullptr, stored};
    } else {
      build_bounds(metric);
    }
  }
}

// x of the pair (node j, its parent) for an image metric (see the header): the steps its
// table's level pairs cross, per bucket, over the pair's denominator.
void LazyErrors::bound_row(ErrorMetric metric, int parent_mean, int mean, const ErrorModel::NodeView& v,
                           double* row) {
  // Adds `count` for every level step of [a, b) (either order) to its bucket of `row`.
  auto cross = [](double* r, int a, int b, double count) {
    if (a > b) std::swap(a, b);
    while (a < b) {
      const int bucket = a / kBucketLevels, end = std::min(b, (bucket + 1) * kBucketLevels);
      r[bucket] += count * (end - a);
      a = end;
    }
  };
  for (const ErrorModel::Entry* e = v.entries; e != v.entries_end; ++e) {
    const double c = static_cast<double>(e->count);
    if (metric == ErrorMetric::kImage) {
      cross(row, e->parent, parent_mean, c);
      cross(row, e->child, mean, c);
    } else {
      cross(row, e->parent, e->child, c);
    }
  }
  const double denom = metric == ErrorMetric::kImageDe ? static_cast<double>(std::max<uint64_t>(v.valid_voxels, 1))
                                                       : pair_denominator(v.valid_voxels);
  for (int b = 0; b < kBuckets; ++b) row[b] /= denom;
}

// X = Eqn 1 over x, bottom-up as ErrorModel::aggregate, per bucket, rounded up.
std::shared_ptr<std::vector<float>> LazyErrors::aggregate_bounds(const ErrorModel& m, const std::vector<double>& x) {
  const int64_t n = m.node_count();
  const int width = kBuckets;
  auto built = std::make_shared<std::vector<float>>(static_cast<size_t>(n) * width, 0.0f);
  std::vector<float>& out = *built;
  std::vector<double> sum(static_cast<size_t>(n) * width, 0.0), best(static_cast<size_t>(n) * width, 0.0);
  for (int64_t i = n - 1; i >= 0; --i) {
    const int32_t p = static_cast<int32_t>(m.parent_index(i));
    for (int b = 0; b < width; ++b) {
      const size_t k = static_cast<size_t>(i) * width + b;
      const double e = m.is_leaf(i) ? 0.0 : sum[k] + best[k];
      out[k] = round_up(e * kBoundMargin);
      if (p >= 0) {
        const size_t q = static_cast<size_t>(p) * width + b;
        sum[q] += x[k];
        best[q] = std::max(best[q], e);
      }
    }
  }
  return built;
}

// One pass over every node's table for x, then X.
void LazyErrors::build_bounds(ErrorMetric metric) {
  const ErrorModel& m = *model_;
  const int64_t n = m.node_count();
  std::vector<double> x(static_cast<size_t>(n) * kBuckets, 0.0);
  // One pass over every node's record (and for an image error its table): from the resident
  // arrays, or read from the store on pass_threads() threads, each row its own. A node whose
  // parent's quantised subtree range is one level is not read: every cell of its table is
  // (L, L), the parent's and its own mean level are L, and its row of x is exactly 0 (at 2.4 M
  // nodes of the rm volume, 74% of them: its air).
  // Every node passes the skip test once (read or not): the progress counts them.
  std::atomic<int64_t> passed{0};
  std::mutex reporting;
  auto single_level_parent = [&](int64_t j) {
    if (progress_ && (passed.fetch_add(1, std::memory_order_relaxed) + 1) % 4096 == 0) {
      std::unique_lock<std::mutex> one(reporting, std::try_to_lock);
      if (one.owns_lock()) progress_(passed.load(std::memory_order_relaxed), n);
    }
    const int64_t p = m.parent_index(j);
    return p >= 0 && m.summary(p).range_lo == m.summary(p).range_hi;
  };
  // With the TF known (set before the metric's first use), the pass also computes each pair
  // error it reads the table for, so that the first evaluation of this TF reads no table
  // again (at 2.4 M nodes, ~45 s of decoding). NaN: not read here.
  std::shared_ptr<std::vector<double>> pairs;
  if (have_tf_ && metric == metric_ && image_tables_)
    pairs = std::make_shared<std::vector<double>>(static_cast<size_t>(n), std::numeric_limits<double>::quiet_NaN());
  const Status st = m.for_each_view(true, [&](int64_t j, const ErrorModel::NodeView& v) -> Status {
    if (cancelled()) return Status::Unavailable("cancelled");
    const int32_t p = static_cast<int32_t>(m.parent_index(j));
    if (p < 0) return Status::Ok();
    bound_row(metric, m.mean_level(p), m.mean_level(j), v, &x[static_cast<size_t>(j) * kBuckets]);
    if (pairs) (*pairs)[j] = pair_error_from(static_cast<int32_t>(j), v);  // each node's its own
    return Status::Ok();
  }, single_level_parent, pass_threads());
  if (cancelled()) return;  // X stays unbuilt: this object is thrown away
  if (progress_) progress_(n, n);
  if (st.ok()) pass_pairs_ = std::move(pairs), pairs_from_pass_ = true;
  if (!st.ok()) {
    // A store that cannot be read through: no bound prunes, so the errors stay those of
    // what can be read; the model keeps the status for the caller.
    m.note_error(st);
    bounds_failed_[metric_slot(metric)] = true;
  }
  std::shared_ptr<std::vector<float>> built = aggregate_bounds(m, x);
  bound_x_[metric_slot(metric)] = BoundX{built, built->data()};
}

Status LazyErrors::WriteTablesFile(const Store& store, int threads,
                                   const std::function<void(int64_t, int64_t)>& progress) {
  constexpr ErrorMetric kStored = ErrorMetric::kImage;  // the image metric of `voltree view --metric image`
  std::vector<double> x;
  auto each = [&](const ErrorModel& m, int64_t j, const ErrorModel::NodeView& v) {
    const int32_t p = static_cast<int32_t>(m.parent_index(j));
    if (p >= 0) bound_row(kStored, m.mean_level(p), m.mean_level(j), v, &x[static_cast<size_t>(j) * kBuckets]);
  };
  auto finish = [&](const ErrorModel& m, TablesFileWriter& w) -> Status {
    if (x.size() != static_cast<size_t>(m.node_count()) * kBuckets)
      return Status::Internal("the tables file's bounds: the model's node count is not the layout's");
    std::shared_ptr<std::vector<float>> built = aggregate_bounds(m, x);
    return w.add_bounds(static_cast<uint32_t>(kStored), kBuckets, *built);
  };
  // Sized from the layout before the pass (the model's node count is the layout's: checked).
  x.assign(static_cast<size_t>(store.layout().node_count()) * kBuckets, 0.0);
  RETURN_IF_ERROR(ErrorModel::WriteTablesFile(store, threads, progress, each, finish));
  // Read back as a viewer will: the header, the directory, every chunk and the bounds.
  ASSIGN_OR_RETURN(auto written, TablesMap::Open(store.path(), store.header_checksum(), store.layout().node_count()));
  return written->check_all();
}

double LazyErrors::tf_factor(int32_t node) const {
  if (metric_ == ErrorMetric::kMse || metric_ == ErrorMetric::kSnrmse || metric_ == ErrorMetric::kImageDe) return 1.0;
  const SummaryEntry& s = model_->summary(node);
  const int lo = s.range_lo, hi = s.range_hi, k = lo * 256 + hi;
  if (d_max_[k] == 0) return 0.0;  // one colour over the range: every pair error is exactly 0
  const ErrorOptions& o = model_->options_;
  const double inf = std::numeric_limits<double>::infinity();
  // lum = (m_i² + m_j² + C1)/(2 m_i m_j + C1): at most its value over the range's extreme
  // magnitudes, and at most 1 + (m_i − m_j)²/C1 with |m_i − m_j| ≤ D(q(m_i), q(m_j)), no more
  // than the mean gap times the largest step in the range (or D⁺).
  const double lum_den = 2 * m_min_[k] * m_min_[k] + o.c1;
  double lum = lum_den > 0 ? (2 * m_max_[k] * m_max_[k] + o.c1) / lum_den : inf;
  if (o.c1 > 0) {
    double step = 0;
    for (int b = lo / kBucketLevels; b <= std::min(hi, 254) / kBucketLevels; ++b) step = std::max(step, bucket_step_[b]);
    const double gap = std::min(d_max_[k], s.mean_gap * step);
    lum = std::min(lum, 1 + gap * gap / o.c1);
  }
  if (metric_ == ErrorMetric::kImage) return lum * d_max_[k] / 2;
  const double con = o.c2 > 0 ? 1 + 4 * d_max_[k] * d_max_[k] / o.c2 : inf;
  return lum * con;
}

double LazyErrors::bound(int32_t node) const {
  const double c = model_->options_.leaf_error;
  // max(0, ·) in Eqn 1, or bounds that could not be read: no pruning.
  if (c < 0 || bounds_failed_[metric_slot(metric_)]) return std::numeric_limits<double>::infinity();
  double sum = 0;
  if (metric_ == ErrorMetric::kMse || metric_ == ErrorMetric::kSnrmse) {
    const SummaryEntry& s = model_->summary(node);
    sum = metric_ == ErrorMetric::kMse ? s.x_mse : s.x_snrmse;
  } else {
    const float* x = bound_x_[metric_slot(metric_)].data;
    if (!x) return std::numeric_limits<double>::infinity();  // cancelled while X was built
    const float* row = x + static_cast<size_t>(node) * kBuckets;
    for (int b = 0; b < kBuckets; ++b) sum += bucket_step_[b] * row[b];
  }
  const double k = sum == 0 ? 0.0 : tf_factor(node);
  return (c + k * sum) * kBoundMargin;
}

// ErrorModel::compute's per-pair arithmetic, term for term.
double LazyErrors::pair_error(int32_t j) const {
  const ErrorModel& m = *model_;
  const int32_t p = static_cast<int32_t>(m.parent_index(j));
  if (p < 0) return 0;
  // The data-space errors are the summary's copy of the record's: no record read.
  if (metric_ == ErrorMetric::kMse) return m.summary(j).mse;
  if (metric_ == ErrorMetric::kSnrmse) return m.summary(j).snrmse;
  return pair_error_from(j, m.view(j, true));
}

double LazyErrors::pair_error_from(int32_t j, const ErrorModel::NodeView& v) const {
  const ErrorModel& m = *model_;
  const int32_t p = static_cast<int32_t>(m.parent_index(j));
  const ColourTables& tables = tables_;
  const double* ri = tables.row(m.mean_level(p));
  const double* rj = tables.row(m.mean_level(j));
  double cov = 0, var_i = 0, var_j = 0;
  ErrorModel::pair_sums(metric_, v, tables, ri, rj, &cov, &var_i, &var_j);
  if (metric_ == ErrorMetric::kImageDe) return cov / static_cast<double>(std::max<uint64_t>(v.valid_voxels, 1));
  return ErrorModel::image_pair_error(cov, var_i, var_j, v.valid_voxels, tables.magnitude[m.mean_level(p)],
                                      tables.magnitude[m.mean_level(j)], m.options_)
      .error;
}

// Eqn 1 as ErrorModel::aggregate sums it: Σ_j e_ij over the children in decreasing index
// (its backward sweep), plus the largest child error, starting from 0.
double LazyErrors::evaluate(int32_t node) {
  if (model_->is_leaf(node)) return model_->options_.leaf_error;
  if (auto it = raw_.find(node); it != raw_.end()) return it->second;
  if (cancelled()) return 0;  // not kept: the object is thrown away
  ++nodes_evaluated_;
  int32_t kids[8];
  const int32_t* begin = kids;
  const int32_t* end = kids + model_->children(node, kids);
  double sum = 0;
  const std::vector<double>* known = pass_pairs_.get();
  for (const int32_t* c = end; c != begin;) {
    const int32_t j = *--c;
    // The bounds' pass computed it for this TF (NaN: a node the pass did not read).
    if (known != nullptr && !std::isnan((*known)[j])) {
      sum += (*known)[j];
      continue;
    }
    sum += pair_error(j);
    ++pairs_computed_;
  }
  // The children by decreasing bound; the first whose bound cannot beat the best so far
  // ends the search (ties broken by index, so the order is deterministic).
  struct Candidate {
    double bound;
    int32_t index;
  };
  Candidate order[8];
  int count = 0;
  for (const int32_t* c = begin; c != end && count < 8; ++c) order[count++] = {bound(*c), *c};
  std::sort(order, order + count, [](const Candidate& a, const Candidate& b) {
    return a.bound != b.bound ? a.bound > b.bound : a.index < b.index;
  });
  double best = 0;
  for (int k = 0; k < count; ++k) {
    if (order[k].bound <= best) break;
    best = std::max(best, evaluate(order[k].index));
  }
  const double e = sum + best;
  raw_.emplace(node, e);
  return e;
}

double LazyErrors::raw_error(int64_t i) { return evaluate(static_cast<int32_t>(i)); }

std::vector<int32_t> LazyErrors::tables_the_pass_spared() const {
  std::vector<int32_t> out;
  const std::vector<double>* known = pass_pairs_.get();
  if (known == nullptr || !pairs_from_pass_) return out;  // pairs computed ahead read their tables
  int32_t kids[8];
  for (const auto& [node, e] : raw_) {
    const int k = model_->children(node, kids);
    for (int c = 0; c < k; ++c)
      if (!std::isnan((*known)[kids[c]])) out.push_back(kids[c]);
  }
  std::sort(out.begin(), out.end());  // the store's key order
  return out;
}

double LazyErrors::normaliser() {
  if (normaliser_ < 0) {
    if (ahead_ && ahead_allowed_ && is_image_metric(metric_) && !pass_pairs_ && model_->node_count() > 0)
      compute_pairs_ahead();
    // The root's error is the largest (every e_ij >= 0, so a parent's e is at least each
    // child's): the eager pass's max over all nodes.
    const double top = model_->node_count() > 0 ? evaluate(0) : 0.0;
    normaliser_ = top > 0 ? top : 1.0;
    // The bounds prune little when this evaluation reached a quarter of the inner nodes it
    // could reach or more (the image errors at scale): the next computes its pairs ahead.
    if (is_image_metric(metric_) && !cancelled()) ahead_ = nodes_evaluated_ * 4 >= reachable_inner();
  }
  return normaliser_;
}

int64_t LazyErrors::reachable_inner() {
  if (reachable_inner_ < 0) {
    const ErrorModel& m = *model_;
    reachable_inner_ = 0;
    for (int64_t i = 0; i < m.node_count() && !m.is_leaf(i); ++i)
      reachable_inner_ += m.summary(i).range_lo != m.summary(i).range_hi;
  }
  return reachable_inner_;
}

// The pair errors the evaluation from the root can need, on the cores: those of the
// children of every inner node that is not kept from the last TF, has no kept ancestor, a
// range of more than one level and a bound above 0 (else the branch and bound never
// evaluates it). The same arithmetic as on demand (pair_error_from), so the errors are the
// same bits; only the work is done sooner, and some of it for nodes the search then skips.
void LazyErrors::compute_pairs_ahead() {
  const ErrorModel& m = *model_;
  const int64_t n = m.node_count();
  std::vector<uint8_t> dead(static_cast<size_t>(n), 1);  // its children's pairs are not needed
  for (int64_t p = 0; p < n && !m.is_leaf(p); ++p) {
    const int64_t q = m.parent_index(p);
    const SummaryEntry& e = m.summary(p);
    dead[p] = (q >= 0 && dead[q]) || e.range_lo == e.range_hi || raw_.count(static_cast<int32_t>(p)) > 0 ||
              (p != 0 && bound(static_cast<int32_t>(p)) <= 0);
  }
  auto ahead = std::make_shared<std::vector<double>>(static_cast<size_t>(n), std::numeric_limits<double>::quiet_NaN());
  std::atomic<int64_t> computed{0};
  const std::string thrown = for_chunks(n - 1, 1024, pass_threads(), [&](int64_t b, int64_t e) {
    if (cancelled()) return false;
    int64_t here = 0;
    for (int64_t j = b + 1; j < e + 1; ++j) {
      if (dead[m.parent_index(j)]) continue;
      (*ahead)[j] = pair_error_from(static_cast<int32_t>(j), m.view(j, true));
      ++here;
    }
    computed.fetch_add(here, std::memory_order_relaxed);
    return true;
  });
  if (!thrown.empty()) {
    // Nothing computed ahead is lost: the search computes what it needs on demand.
    m.note_error(Status::Internal("computing pair errors ahead: " + thrown));
    return;
  }
  if (cancelled()) return;
  pairs_ahead_ = computed.load();
  pass_pairs_ = std::move(ahead);
  pairs_from_pass_ = false;
}

double LazyErrors::error(int64_t i) {
  const double n = normaliser();
  return raw_error(i) / n;
}

double LazyErrors::emission(int64_t i) const { return tables_.magnitude[model_->mean_level(i)]; }

double LazyErrors::histogram_emission(int64_t i) const { return model_->histogram_mean(i, tables_.magnitude); }

double LazyErrors::histogram_opacity(int64_t i) const { return model_->histogram_mean(i, tables_.opacity); }

int64_t LazyErrors::memory_bytes() const {
  int64_t b = 0;
  for (const BoundX& x : bound_x_) b += x.owned ? static_cast<int64_t>(x.owned->capacity() * sizeof(float)) : 0;
  if (pass_pairs_) b += static_cast<int64_t>(pass_pairs_->capacity() * sizeof(double));
  b += static_cast<int64_t>((d_max_.capacity() + m_min_.capacity() + m_max_.capacity()) *
                            sizeof(double)) +
       static_cast<int64_t>(tables_.d.capacity() * sizeof(double));
  // An unordered_map node: the pair, the next pointer and the cached hash; one bucket each.
  b += static_cast<int64_t>(raw_.size() * (sizeof(std::pair<const int32_t, double>) + 2 * sizeof(void*)) +
                            raw_.bucket_count() * sizeof(void*));
  return b;
}

}  // namespace voltree
