#include "storage/errors.h"

#include <algorithm>
#include <cmath>

#include "storage/enum_names.h"

namespace voltree {

namespace {
constexpr EnumNames<ErrorMetric, 5> kErrorNames{{{ErrorMetric::kImage, "image"},
                                                 {ErrorMetric::kMse, "mse"},
                                                 {ErrorMetric::kSnrmse, "snrmse"},
                                                 {ErrorMetric::kImageCd, "image-cd"},
                                                 {ErrorMetric::kImageDe, "image-de"}}};
}  // namespace

const char* error_metric_name(ErrorMetric m) { return enum_name(kErrorNames, m); }
std::optional<ErrorMetric> parse_error_metric(std::string_view s) { return parse_enum(kErrorNames, s); }

void ColourTables::build(const TransferFunction& tf, const Quantizer& q) {
  build(TfTables::Build(tf), q);
}

void ColourTables::build(const TfTables& tf, const Quantizer& q) {
  for (int x = 0; x < 256; ++x) {
    const Rgba c = tf.sample(q.level_value(x));
    f[x] = opacity_weighted_luv(c);
    opacity[x] = c.a;
    magnitude[x] = luv_magnitude(f[x]);
  }
  d.resize(256 * 256);
  for (int x = 0; x < 256; ++x) {
    d[x * 256 + x] = 0;
    for (int y = x + 1; y < 256; ++y) d[x * 256 + y] = d[y * 256 + x] = delta_e(f[x], f[y]);
  }
}

// --- loading ---------------------------------------------------------------------------

Status ErrorModel::add_node(NodeId id, const NodeRecord& record, const Histogram& histogram,
                            const CorrTable* corr) {
  if (!ids_.empty() && id.raw() <= ids_.back())
    return Status::Internal(id.ToString() + ": nodes not in key order");
  ids_.push_back(id.raw());
  records_.push_back(record);
  level_.push_back(static_cast<uint8_t>(id.level()));
  mean_level_.push_back(quantizer_.quantize(record.mean));

  // The histogram: the child side of Eqn 8.
  if (histogram.total() != record.valid_voxels)
    return Status::Corruption(id.ToString() + ": histogram holds " +
                              std::to_string(histogram.total()) + " voxels, the node " +
                              std::to_string(record.valid_voxels));
  if (hist_begin_.empty()) hist_begin_.push_back(0);
  for (uint32_t x = 0; x < 256; ++x)
    if (histogram.count[x] != 0) hist_bins_.push_back({x, histogram.count[x]});
  hist_begin_.push_back(hist_bins_.size());

  // The correspondence table (Eqn 7) and its parent marginal (the parent side of Eqn 8).
  if (entry_begin_.empty()) entry_begin_.push_back(0);
  if (marginal_begin_.empty()) marginal_begin_.push_back(0);
  if (id.level() > 0) {
    if (corr == nullptr) return Status::Internal(id.ToString() + ": no correspondence table");
    std::array<uint64_t, 256> parent_marginal{}, child_marginal{};
    for (const CorrEntry& e : corr->entries) {
      if (e.count == 0) continue;
      entries_.push_back({e.parent, e.child, e.count});
      parent_marginal[e.parent] += e.count;
      child_marginal[e.child] += e.count;
    }
    for (uint32_t x = 0; x < 256; ++x) {
      if (child_marginal[x] != histogram.count[x])
        return Status::Corruption(id.ToString() + ": correspondence table's child marginal (" +
                                  std::to_string(child_marginal[x]) + ") differs from the "
                                  "histogram (" + std::to_string(histogram.count[x]) +
                                  ") at level " + std::to_string(x));
      if (parent_marginal[x] != 0)
        marginal_bins_.push_back({x, static_cast<uint32_t>(parent_marginal[x])});
    }
  }
  entry_begin_.push_back(entries_.size());
  marginal_begin_.push_back(marginal_bins_.size());
  return Status::Ok();
}

Status ErrorModel::finish(const Layout& layout) {
  leaf_level_ = layout.leaf_level();
  const int64_t n = node_count();
  if (n != layout.node_count())
    return Status::Corruption(std::to_string(n) + " nodes, the layout has " +
                              std::to_string(layout.node_count()));
  parent_.resize(n);
  for (int64_t i = 0; i < n; ++i) {
    const NodeId id(ids_[i]);
    if (!layout.exists(id)) return Status::Corruption(id.ToString() + ": outside the layout");
    parent_[i] = id.level() == 0 ? -1 : static_cast<int32_t>(index_of(layout.parent(id)));
    if (id.level() > 0 && parent_[i] < 0)
      return Status::Corruption(id.ToString() + ": its parent has no record");
  }
  // Subtree value ranges (errors.h): from the records, or bounded from min/max.
  exact_ranges_ = n > 0;
  for (int64_t i = 0; i < n; ++i) exact_ranges_ = exact_ranges_ && records_[i].has_ranges;
  subtree_lo_.resize(n);
  subtree_hi_.resize(n);
  for (int64_t i = 0; i < n; ++i) {
    const NodeRecord& r = records_[i];
    if (exact_ranges_) {
      subtree_lo_[i] = r.subtree_min;
      subtree_hi_[i] = r.subtree_max;
      continue;
    }
    // The brick bound: this node's and its same-level neighbours' [min, max].
    const NodeId id(ids_[i]);
    const Int3 p = id.position();
    double lo = r.min, hi = r.max;
    for (int dz = -1; dz <= 1; ++dz)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          if (p.x + dx < 0 || p.y + dy < 0 || p.z + dz < 0) continue;
          const NodeId q = NodeId::Make(id.level(), p.x + dx, p.y + dy, p.z + dz);
          if (!layout.exists(q)) continue;
          const int64_t k = index_of(q);
          if (k < 0) continue;
          lo = std::min(lo, records_[k].min);
          hi = std::max(hi, records_[k].max);
        }
    subtree_lo_[i] = lo;
    subtree_hi_[i] = hi;
  }
  if (!exact_ranges_) {
    // Children have larger indices than their parents: one backward sweep.
    for (int64_t i = n - 1; i > 0; --i) {
      const int32_t q = parent_[i];
      if (q < 0) continue;
      subtree_lo_[q] = std::min(subtree_lo_[q], subtree_lo_[i]);
      subtree_hi_[q] = std::max(subtree_hi_[q], subtree_hi_[i]);
    }
  }
  entries_.shrink_to_fit();
  marginal_bins_.shrink_to_fit();
  hist_bins_.shrink_to_fit();
  return Status::Ok();
}

Result<ErrorModel> ErrorModel::Load(const Store& store, ErrorOptions options) {
  ErrorModel m;
  m.options_ = options;
  m.quantizer_ = store.meta().quantizer;
  const int64_t expected = store.layout().node_count();
  m.ids_.reserve(expected);
  m.records_.reserve(expected);
  Status st = store.for_each_node([&](NodeId id, const NodeRecord& r) -> Status {
    ASSIGN_OR_RETURN(Histogram h, store.histogram(id));
    if (id.level() == 0) return m.add_node(id, r, h, nullptr);
    ASSIGN_OR_RETURN(CorrTable t, store.correspondence(id));
    return m.add_node(id, r, h, &t);
  });
  if (st.ok()) st = m.finish(store.layout());
  if (!st.ok()) return st.WithContext(store.path());
  return m;
}

Result<ErrorModel> ErrorModel::FromTables(const Layout& layout, const Quantizer& quantizer,
                                          std::vector<NodeTables> nodes, ErrorOptions options) {
  std::sort(nodes.begin(), nodes.end(),
            [](const NodeTables& a, const NodeTables& b) { return a.id < b.id; });
  ErrorModel m;
  m.options_ = options;
  m.quantizer_ = quantizer;
  for (const NodeTables& t : nodes)
    RETURN_IF_ERROR(m.add_node(t.id, t.record, t.histogram, &t.correspondence));
  RETURN_IF_ERROR(m.finish(layout));
  return m;
}

int64_t ErrorModel::index_of(NodeId id) const {
  const auto it = std::lower_bound(ids_.begin(), ids_.end(), id.raw());
  return it != ids_.end() && *it == id.raw() ? it - ids_.begin() : -1;
}

int64_t ErrorModel::memory_bytes() const {
  auto bytes = [](const auto& v) {
    return static_cast<int64_t>(v.capacity() * sizeof(typename std::decay_t<decltype(v)>::value_type));
  };
  return bytes(ids_) + bytes(subtree_lo_) + bytes(subtree_hi_) + bytes(parent_) + bytes(level_) + bytes(mean_level_) + bytes(records_) +
         bytes(entry_begin_) + bytes(entries_) + bytes(marginal_begin_) + bytes(marginal_bins_) +
         bytes(hist_begin_) + bytes(hist_bins_);
}

// --- computing -------------------------------------------------------------------------

ErrorModel::PairTerms ErrorModel::image_pair_error(double sum_cov, double sum_var_i,
                                                   double sum_var_j, uint64_t voxels,
                                                   double m_i, double m_j,
                                                   const ErrorOptions& o) {
  // 1/(N-1) of Eqns 7-8; a one-voxel child (N = 1) divides by 1.
  const double denom = voxels > 1 ? static_cast<double>(voxels - 1) : 1.0;
  PairTerms t;
  t.covariance = sum_cov / denom;
  const double var_i = sum_var_i / denom, var_j = sum_var_j / denom;
  // Written so that equal inputs give exactly 1: x*x + x*x == 2*x*x, and sqrt(v*v) == v
  // in IEEE arithmetic.
  t.luminance = (m_i * m_i + m_j * m_j + o.c1) / (2 * m_i * m_j + o.c1);
  t.contrast = (var_i + var_j + o.c2) / (2 * std::sqrt(var_i * var_j) + o.c2);
  t.error = t.covariance * t.luminance * t.contrast;
  return t;
}

void ErrorModel::aggregate(NodeErrors* out) const {
  const int64_t n = node_count();
  // raw_error accumulates Σ_j e_ij and error max_j e(b_j) of each node's children until
  // the node itself is reached; children have larger indices than their parents (the
  // index is in key order, level first), so one backward sweep finalises every node.
  std::fill(out->raw_error.begin(), out->raw_error.end(), 0.0);
  std::fill(out->error.begin(), out->error.end(), 0.0);
  double top = 0;
  for (int64_t i = n - 1; i >= 0; --i) {
    const double e = is_leaf(i) ? options_.leaf_error : out->raw_error[i] + out->error[i];
    out->raw_error[i] = e;
    top = std::max(top, e);
    const int32_t p = parent_[i];
    if (p >= 0) {
      out->raw_error[p] += out->pair_error[i];
      out->error[p] = std::max(out->error[p], e);
    }
  }
  out->normaliser = top > 0 ? top : 1.0;
  for (int64_t i = 0; i < n; ++i) out->error[i] = out->raw_error[i] / out->normaliser;
}

void ErrorModel::compute(const TransferFunction& tf, ErrorMetric metric, NodeErrors* out) const {
  compute(TfTables::Build(tf), metric, out);
}

NodeErrors ErrorModel::compute(const TfTables& tf, ErrorMetric metric) const {
  NodeErrors out;
  compute(tf, metric, &out);
  return out;
}

double ErrorModel::histogram_mean(int64_t i, const std::array<double, 256>& per_level) const {
  double sum = 0;
  uint64_t voxels = 0;
  for (uint64_t k = hist_begin_[i], end = hist_begin_[i + 1]; k < end; ++k) {
    sum += static_cast<double>(hist_bins_[k].count) * per_level[hist_bins_[k].level];
    voxels += hist_bins_[k].count;
  }
  return voxels > 0 ? sum / static_cast<double>(voxels) : 0;
}

void ErrorModel::compute(const TfTables& tf, ErrorMetric metric, NodeErrors* out) const {
  const int64_t n = node_count();
  out->metric = metric;
  out->error.resize(n);
  out->raw_error.resize(n);
  out->emission.resize(n);
  out->histogram_emission.resize(n);
  out->histogram_opacity.resize(n);
  out->pair_error.resize(n);
  const bool image = is_image_metric(metric);
  out->covariance.resize(image ? n : 0);
  out->luminance.resize(image ? n : 0);
  out->contrast.resize(image ? n : 0);

  ColourTables& tables = out->tables;
  tables.build(tf, quantizer_);
  for (int64_t i = 0; i < n; ++i) {
    out->emission[i] = tables.magnitude[mean_level_[i]];
    out->histogram_emission[i] = histogram_mean(i, tables.magnitude);
    out->histogram_opacity[i] = histogram_mean(i, tables.opacity);
  }

  const Entry* entries = entries_.data();
  const Bin* marg = marginal_bins_.data();
  const Bin* hist = hist_bins_.data();
  for (int64_t j = 0; j < n; ++j) {
    const int32_t p = parent_[j];
    if (p < 0) {
      out->pair_error[j] = 0;
      if (image) out->covariance[j] = 0, out->luminance[j] = 1, out->contrast[j] = 1;
      continue;
    }
    if (metric == ErrorMetric::kMse) {
      out->pair_error[j] = records_[j].mse;
      continue;
    }
    if (metric == ErrorMetric::kSnrmse) {
      out->pair_error[j] = records_[j].snrmse;
      continue;
    }
    // Rows of D: the ΔE of every level from the parent's and the child's mean colour.
    const double* ri = tables.row(mean_level_[p]);
    const double* rj = tables.row(mean_level_[j]);
    double cov = 0, var_i = 0, var_j = 0;
    if (metric == ErrorMetric::kImage) {
      for (uint64_t k = entry_begin_[j], end = entry_begin_[j + 1]; k < end; ++k)
        cov += static_cast<double>(entries[k].count) * ri[entries[k].parent] * rj[entries[k].child];
    } else {
      // D(x, y): the distance between the interpolated parent's and the child's colour.
      for (uint64_t k = entry_begin_[j], end = entry_begin_[j + 1]; k < end; ++k)
        cov += static_cast<double>(entries[k].count) * tables.row(entries[k].parent)[entries[k].child];
      if (metric == ErrorMetric::kImageDe) {
        const uint64_t voxels = std::max<uint64_t>(records_[j].valid_voxels, 1);
        out->pair_error[j] = out->covariance[j] = cov / static_cast<double>(voxels);
        out->luminance[j] = out->contrast[j] = 1;
        continue;
      }
    }
    for (uint64_t k = marginal_begin_[j], end = marginal_begin_[j + 1]; k < end; ++k) {
      const double d = ri[marg[k].level];
      var_i += static_cast<double>(marg[k].count) * d * d;
    }
    for (uint64_t k = hist_begin_[j], end = hist_begin_[j + 1]; k < end; ++k) {
      const double d = rj[hist[k].level];
      var_j += static_cast<double>(hist[k].count) * d * d;
    }
    const PairTerms t = image_pair_error(cov, var_i, var_j, records_[j].valid_voxels,
                                         tables.magnitude[mean_level_[p]],
                                         tables.magnitude[mean_level_[j]], options_);
    out->pair_error[j] = t.error;
    out->covariance[j] = t.covariance;
    out->luminance[j] = t.luminance;
    out->contrast[j] = t.contrast;
  }
  aggregate(out);
}

NodeErrors ErrorModel::compute(const TransferFunction& tf, ErrorMetric metric) const {
  NodeErrors out;
  compute(tf, metric, &out);
  return out;
}

}  // namespace voltree
