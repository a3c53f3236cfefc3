#include "storage/errors.h"

#include <algorithm>
#include <cmath>
#include <list>
#include <mutex>
#include <unordered_map>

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

int64_t ErrorModel::Tables::bytes() const {
  return static_cast<int64_t>(sizeof(Tables) + entries.capacity() * sizeof(Entry) +
                              (marginal.capacity() + hist.capacity()) * sizeof(Bin));
}

Status ErrorModel::make_tables(NodeId id, uint64_t valid_voxels, const Histogram& histogram,
                               const CorrTable* corr, Tables* out) {
  out->entries.clear();
  out->marginal.clear();
  out->hist.clear();
  // The histogram: the child side of Eqn 8.
  if (histogram.total() != valid_voxels)
    return Status::Corruption(id.ToString() + ": histogram holds " +
                              std::to_string(histogram.total()) + " voxels, the node " +
                              std::to_string(valid_voxels));
  for (uint32_t x = 0; x < 256; ++x)
    if (histogram.count[x] != 0) out->hist.push_back({x, histogram.count[x]});
  // The correspondence table (Eqn 7) and its parent marginal (the parent side of Eqn 8).
  if (id.level() > 0) {
    if (corr == nullptr) return Status::Internal(id.ToString() + ": no correspondence table");
    std::array<uint64_t, 256> parent_marginal{}, child_marginal{};
    for (const CorrEntry& e : corr->entries) {
      if (e.count == 0) continue;
      out->entries.push_back({e.parent, e.child, e.count});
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
        out->marginal.push_back({x, static_cast<uint32_t>(parent_marginal[x])});
    }
  }
  return Status::Ok();
}

Status ErrorModel::add_node(NodeId id, const NodeRecord& record, const Histogram& histogram,
                            const CorrTable* corr) {
  if (!ids_.empty() && id.raw() <= ids_.back())
    return Status::Internal(id.ToString() + ": nodes not in key order");
  ids_.push_back(id.raw());
  records_.push_back(record);
  level_.push_back(static_cast<uint8_t>(id.level()));
  mean_level_.push_back(quantizer_.quantize(record.mean));
  subtree_lo_.push_back(record.has_ranges ? record.subtree_min : record.min);
  subtree_hi_.push_back(record.has_ranges ? record.subtree_max : record.max);

  Tables t;
  RETURN_IF_ERROR(make_tables(id, record.valid_voxels, histogram, corr, &t));
  if (hist_begin_.empty()) hist_begin_.push_back(0);
  if (entry_begin_.empty()) entry_begin_.push_back(0);
  if (marginal_begin_.empty()) marginal_begin_.push_back(0);
  hist_bins_.insert(hist_bins_.end(), t.hist.begin(), t.hist.end());
  entries_.insert(entries_.end(), t.entries.begin(), t.entries.end());
  marginal_bins_.insert(marginal_bins_.end(), t.marginal.begin(), t.marginal.end());
  hist_begin_.push_back(hist_bins_.size());
  entry_begin_.push_back(entries_.size());
  marginal_begin_.push_back(marginal_bins_.size());
  return Status::Ok();
}

Status ErrorModel::finish(const Layout& layout, bool every_record_has_ranges) {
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
  // Subtree value ranges (errors.h): from the records (already in subtree_lo_/hi_), or
  // bounded from each node's min/max (which subtree_lo_/hi_ hold until here).
  exact_ranges_ = n > 0 && every_record_has_ranges;
  if (!exact_ranges_) {
    // Each node's own [min, max]: the records' (resident), else what Open left there.
    std::vector<double> node_min = subtree_lo_, node_max = subtree_hi_;
    if (static_cast<int64_t>(records_.size()) == n) {
      for (int64_t i = 0; i < n; ++i) node_min[i] = records_[i].min, node_max[i] = records_[i].max;
    }
    for (int64_t i = 0; i < n; ++i) {
      // The brick bound: this node's and its same-level neighbours' [min, max].
      const NodeId id(ids_[i]);
      const Int3 p = id.position();
      double lo = node_min[i], hi = node_max[i];
      for (int dz = -1; dz <= 1; ++dz)
        for (int dy = -1; dy <= 1; ++dy)
          for (int dx = -1; dx <= 1; ++dx) {
            if (p.x + dx < 0 || p.y + dy < 0 || p.z + dz < 0) continue;
            const NodeId q = NodeId::Make(id.level(), p.x + dx, p.y + dy, p.z + dz);
            if (!layout.exists(q)) continue;
            const int64_t k = index_of(q);
            if (k < 0) continue;
            lo = std::min(lo, node_min[k]);
            hi = std::max(hi, node_max[k]);
          }
      subtree_lo_[i] = lo;
      subtree_hi_[i] = hi;
    }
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

ErrorModel ErrorModel::Empty(const Store& store, const ErrorOptions& options) {
  ErrorModel m;
  m.options_ = options;
  m.quantizer_ = store.meta().quantizer;
  const int64_t expected = store.layout().node_count();
  m.ids_.reserve(expected);
  m.level_.reserve(expected);
  m.mean_level_.reserve(expected);
  m.subtree_lo_.reserve(expected);
  m.subtree_hi_.reserve(expected);
  return m;
}

Result<ErrorModel> ErrorModel::Load(const Store& store, ErrorOptions options) {
  ErrorModel m = Empty(store, options);
  m.records_.reserve(store.layout().node_count());
  bool ranges = true;
  Status st = store.for_each_node([&](NodeId id, const NodeRecord& r) -> Status {
    ranges = ranges && r.has_ranges;
    ASSIGN_OR_RETURN(Histogram h, store.histogram(id));
    if (id.level() == 0) return m.add_node(id, r, h, nullptr);
    ASSIGN_OR_RETURN(CorrTable t, store.correspondence(id));
    return m.add_node(id, r, h, &t);
  });
  if (st.ok()) st = m.finish(store.layout(), ranges);
  if (!st.ok()) return st.WithContext(store.path());
  return m;
}

// --- store-backed ----------------------------------------------------------------------

// A store-backed model drops its pages of the store's map every this many node reads
// (Store::drop_mapped_pages): the kernel maps 64 KiB around each fault, so 1024 reads can
// leave up to 64 MiB of the file in the RSS, a pass over every node all of it.
constexpr int64_t kDropEvery = 1024;

// Records and tables read on demand, least recently used out past the byte bound. An entry
// is shared with the views that point into it, so eviction never frees what a view reads.
struct ErrorModel::Cache {
  struct Node {
    double mse = 0, snrmse = 0;
    uint64_t valid_voxels = 0;
    bool has_tables = false;
    Tables tables;
    int64_t bytes() const { return tables.bytes() + static_cast<int64_t>(sizeof(Node)); }
  };
  struct Slot {
    std::shared_ptr<Node> node;
    std::list<int32_t>::iterator age;
  };
  mutable std::mutex mu;
  int64_t limit = 0, bytes = 0;
  std::unordered_map<int32_t, Slot> slots;
  std::list<int32_t> ages;  // most recently used first
  Status status;
  CacheStats stats;
  int64_t memory_bytes() const {
    // An unordered_map node (key, slot, next pointer, hash) and a bucket, a list node.
    return bytes + static_cast<int64_t>(slots.size() * (sizeof(int32_t) + sizeof(Slot) + 2 * sizeof(void*) +
                                                        sizeof(int32_t) + 2 * sizeof(void*)) +
                                        slots.bucket_count() * sizeof(void*));
  }
};

ErrorModel::ErrorModel() = default;
ErrorModel::~ErrorModel() = default;
ErrorModel::ErrorModel(ErrorModel&&) noexcept = default;
ErrorModel& ErrorModel::operator=(ErrorModel&&) noexcept = default;

ErrorModel::ErrorModel(const ErrorModel& o) { *this = o; }

ErrorModel& ErrorModel::operator=(const ErrorModel& o) {
  if (this == &o) return *this;
  options_ = o.options_;
  quantizer_ = o.quantizer_;
  leaf_level_ = o.leaf_level_;
  ids_ = o.ids_;
  parent_ = o.parent_;
  level_ = o.level_;
  mean_level_ = o.mean_level_;
  records_ = o.records_;
  subtree_lo_ = o.subtree_lo_;
  subtree_hi_ = o.subtree_hi_;
  exact_ranges_ = o.exact_ranges_;
  entry_begin_ = o.entry_begin_;
  entries_ = o.entries_;
  marginal_begin_ = o.marginal_begin_;
  marginal_bins_ = o.marginal_bins_;
  hist_begin_ = o.hist_begin_;
  hist_bins_ = o.hist_bins_;
  store_ = o.store_;
  cache_.reset();
  if (o.cache_) {
    cache_ = std::make_unique<Cache>();
    cache_->limit = o.cache_->limit;
  }
  return *this;
}

Result<ErrorModel> ErrorModel::Open(const Store& store, ErrorOptions options, int64_t cache_bytes) {
  ErrorModel m = Empty(store, options);
  bool ranges = true, any_ranges = false;
  Status st = store.for_each_node([&](NodeId id, const NodeRecord& r) -> Status {
    // The pass touches every pack's directory: its pages leave the RSS as it goes.
    if (m.ids_.size() % kDropEvery == kDropEvery - 1) store.drop_mapped_pages();
    if (!m.ids_.empty() && id.raw() <= m.ids_.back())
      return Status::Internal(id.ToString() + ": nodes not in key order");
    ranges = ranges && r.has_ranges;
    any_ranges = any_ranges || r.has_ranges;
    m.ids_.push_back(id.raw());
    m.level_.push_back(static_cast<uint8_t>(id.level()));
    m.mean_level_.push_back(m.quantizer_.quantize(r.mean));
    m.subtree_lo_.push_back(r.has_ranges ? r.subtree_min : r.min);
    m.subtree_hi_.push_back(r.has_ranges ? r.subtree_max : r.max);
    return Status::Ok();
  });
  if (st.ok() && !ranges && any_ranges) {
    // Some records with ranges, some without: the bound needs every node's own min/max.
    int64_t i = 0;
    st = store.for_each_node([&](NodeId, const NodeRecord& r) -> Status {
      if (i >= m.node_count()) return Status::Corruption("the node records changed while read");
      m.subtree_lo_[i] = r.min;
      m.subtree_hi_[i] = r.max;
      ++i;
      return Status::Ok();
    });
  }
  store.drop_mapped_pages();
  if (st.ok()) st = m.finish(store.layout(), ranges);
  if (!st.ok()) return st.WithContext(store.path());
  m.ids_.shrink_to_fit();
  m.level_.shrink_to_fit();
  m.mean_level_.shrink_to_fit();
  m.subtree_lo_.shrink_to_fit();
  m.subtree_hi_.shrink_to_fit();
  m.store_ = &store;
  m.cache_ = std::make_unique<Cache>();
  m.cache_->limit = std::max<int64_t>(cache_bytes, 0);
  return m;
}

Status ErrorModel::status() const {
  if (!cache_) return Status::Ok();
  std::lock_guard<std::mutex> lock(cache_->mu);
  return cache_->status;
}

void ErrorModel::note_error(const Status& st) const {
  if (!cache_ || st.ok()) return;
  std::lock_guard<std::mutex> lock(cache_->mu);
  if (cache_->status.ok()) cache_->status = st;
}

ErrorModel::CacheStats ErrorModel::cache_stats() const {
  if (!cache_) return {};
  std::lock_guard<std::mutex> lock(cache_->mu);
  CacheStats s = cache_->stats;
  s.cached_bytes = cache_->bytes;
  s.cached_nodes = static_cast<int64_t>(cache_->slots.size());
  return s;
}

namespace {

// A store-backed node read: its record, and with `tables` its histogram and table (the
// order of Load: format 5 derives the histogram from the table and decodes it once).
Status read_node(const Store& store, NodeId id, bool tables, double* mse, double* snrmse, uint64_t* valid,
                 Histogram* h, std::optional<CorrTable>* t) {
  ASSIGN_OR_RETURN(NodeRecord r, store.node(id));
  *mse = r.mse;
  *snrmse = r.snrmse;
  *valid = r.valid_voxels;
  if (!tables) return Status::Ok();
  ASSIGN_OR_RETURN(*h, store.histogram(id));
  if (id.level() > 0) {
    ASSIGN_OR_RETURN(CorrTable c, store.correspondence(id));
    t->emplace(std::move(c));
  }
  return Status::Ok();
}

}  // namespace

ErrorModel::NodeView ErrorModel::view(int64_t i, bool tables) const {
  NodeView v;
  if (resident()) {
    const NodeRecord& r = records_[i];
    v.mse = r.mse;
    v.snrmse = r.snrmse;
    v.valid_voxels = r.valid_voxels;
    if (tables) {
      v.entries = entries_.data() + entry_begin_[i];
      v.entries_end = entries_.data() + entry_begin_[i + 1];
      v.marginal = marginal_bins_.data() + marginal_begin_[i];
      v.marginal_end = marginal_bins_.data() + marginal_begin_[i + 1];
      v.hist = hist_bins_.data() + hist_begin_[i];
      v.hist_end = hist_bins_.data() + hist_begin_[i + 1];
    }
    return v;
  }
  Cache& c = *cache_;
  std::shared_ptr<Cache::Node> node;
  {
    std::lock_guard<std::mutex> lock(c.mu);
    auto it = c.slots.find(static_cast<int32_t>(i));
    if (it != c.slots.end() && (!tables || it->second.node->has_tables)) {
      c.ages.splice(c.ages.begin(), c.ages, it->second.age);
      node = it->second.node;
    }
  }
  if (!node) {
    // Read outside the lock (LMDB reads are concurrent), then insert.
    node = std::make_shared<Cache::Node>();
    const NodeId id(ids_[i]);
    Histogram h;
    std::optional<CorrTable> t;
    Status st = read_node(*store_, id, tables, &node->mse, &node->snrmse, &node->valid_voxels, &h, &t);
    if (st.ok() && tables) {
      st = make_tables(id, node->valid_voxels, h, t ? &*t : nullptr, &node->tables);
      // What the cache counts is what it holds: no growth slack.
      node->tables.entries.shrink_to_fit();
      node->tables.marginal.shrink_to_fit();
      node->tables.hist.shrink_to_fit();
    }
    node->has_tables = tables;
    std::unique_lock<std::mutex> lock(c.mu);
    ++(tables ? c.stats.table_reads : c.stats.record_reads);
    if ((c.stats.table_reads + c.stats.record_reads) % kDropEvery == 0) {
      lock.unlock();
      store_->drop_mapped_pages();
      lock.lock();
    }
    if (!st.ok()) {
      // Kept for the caller; the node's tables stay empty (its sums 0).
      if (c.status.ok()) c.status = st.WithContext(store_->path());
      node->tables = Tables{};
    }
    auto it = c.slots.find(static_cast<int32_t>(i));
    if (it != c.slots.end()) {
      c.bytes -= it->second.node->bytes();
      c.ages.erase(it->second.age);
      c.slots.erase(it);
    }
    c.ages.push_front(static_cast<int32_t>(i));
    c.slots.emplace(static_cast<int32_t>(i), Cache::Slot{node, c.ages.begin()});
    c.bytes += node->bytes();
    while (c.bytes > c.limit && c.ages.size() > 1) {
      const int32_t old = c.ages.back();
      auto o = c.slots.find(old);
      c.bytes -= o->second.node->bytes();
      c.slots.erase(o);
      c.ages.pop_back();
    }
  }
  v.mse = node->mse;
  v.snrmse = node->snrmse;
  v.valid_voxels = node->valid_voxels;
  if (tables) {
    v.point_at(node->tables);
  }
  v.keep = std::move(node);
  return v;
}

Status ErrorModel::for_each_view(bool tables, const std::function<Status(int64_t, const NodeView&)>& fn) const {
  const int64_t n = node_count();
  if (resident()) {
    for (int64_t i = 0; i < n; ++i) RETURN_IF_ERROR(fn(i, view(i, tables)));
    return Status::Ok();
  }
  if (!tables) {
    // The records alone: one cursor pass, in key order (= index order).
    int64_t i = 0;
    return store_->for_each_node([&](NodeId id, const NodeRecord& r) -> Status {
      if (i % kDropEvery == kDropEvery - 1) store_->drop_mapped_pages();
      if (i >= n || ids_[i] != id.raw()) return Status::Corruption("the node records changed while read");
      NodeView v;
      v.mse = r.mse;
      v.snrmse = r.snrmse;
      v.valid_voxels = r.valid_voxels;
      return fn(i++, v);
    });
  }
  Tables t;
  for (int64_t i = 0; i < n; ++i) {
    const NodeId id(ids_[i]);
    NodeView v;
    Histogram h;
    std::optional<CorrTable> c;
    if (i % kDropEvery == kDropEvery - 1) store_->drop_mapped_pages();
    RETURN_IF_ERROR(read_node(*store_, id, true, &v.mse, &v.snrmse, &v.valid_voxels, &h, &c));
    RETURN_IF_ERROR(make_tables(id, v.valid_voxels, h, c ? &*c : nullptr, &t));
    v.point_at(t);
    RETURN_IF_ERROR(fn(i, v));
  }
  return Status::Ok();
}

Result<ErrorModel> ErrorModel::FromTables(const Layout& layout, const Quantizer& quantizer,
                                          std::vector<NodeTables> nodes, ErrorOptions options) {
  std::sort(nodes.begin(), nodes.end(),
            [](const NodeTables& a, const NodeTables& b) { return a.id < b.id; });
  ErrorModel m;
  m.options_ = options;
  m.quantizer_ = quantizer;
  bool ranges = true;
  for (const NodeTables& t : nodes) {
    ranges = ranges && t.record.has_ranges;
    RETURN_IF_ERROR(m.add_node(t.id, t.record, t.histogram, &t.correspondence));
  }
  RETURN_IF_ERROR(m.finish(layout, ranges));
  return m;
}

int64_t ErrorModel::index_of(NodeId id) const {
  const auto it = std::lower_bound(ids_.begin(), ids_.end(), id.raw());
  return it != ids_.end() && *it == id.raw() ? it - ids_.begin() : -1;
}

int ErrorModel::children(int64_t index, int32_t out[8]) const {
  if (level_[index] == leaf_level_) return 0;
  constexpr uint64_t kMorton = (uint64_t{1} << 58) - 1;
  const uint64_t first = (static_cast<uint64_t>(level_[index] + 1) << 58) | ((ids_[index] & kMorton) << 3);
  const uint64_t last = first | 7;
  int count = 0;
  for (auto it = std::lower_bound(ids_.begin() + index + 1, ids_.end(), first); it != ids_.end() && *it <= last; ++it)
    out[count++] = static_cast<int32_t>(it - ids_.begin());
  return count;
}

int64_t ErrorModel::memory_bytes() const {
  auto bytes = [](const auto& v) {
    return static_cast<int64_t>(v.capacity() * sizeof(typename std::decay_t<decltype(v)>::value_type));
  };
  int64_t cached = 0;
  if (cache_) {
    std::lock_guard<std::mutex> lock(cache_->mu);
    cached = cache_->memory_bytes();
  }
  return bytes(ids_) + bytes(subtree_lo_) + bytes(subtree_hi_) + bytes(parent_) + bytes(level_) + bytes(mean_level_) + bytes(records_) +
         bytes(entry_begin_) + bytes(entries_) + bytes(marginal_begin_) + bytes(marginal_bins_) +
         bytes(hist_begin_) + bytes(hist_bins_) + cached;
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
  const NodeView v = view(i, true);
  double sum = 0;
  uint64_t voxels = 0;
  for (const Bin* b = v.hist; b != v.hist_end; ++b) {
    sum += static_cast<double>(b->count) * per_level[b->level];
    voxels += b->count;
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

  for (int64_t j = 0; j < n; ++j) {
    const int32_t p = parent_[j];
    if (p < 0) {
      out->pair_error[j] = 0;
      if (image) out->covariance[j] = 0, out->luminance[j] = 1, out->contrast[j] = 1;
      continue;
    }
    const NodeView v = view(j, image);
    if (metric == ErrorMetric::kMse) {
      out->pair_error[j] = v.mse;
      continue;
    }
    if (metric == ErrorMetric::kSnrmse) {
      out->pair_error[j] = v.snrmse;
      continue;
    }
    // Rows of D: the ΔE of every level from the parent's and the child's mean colour.
    const double* ri = tables.row(mean_level_[p]);
    const double* rj = tables.row(mean_level_[j]);
    double cov = 0, var_i = 0, var_j = 0;
    if (metric == ErrorMetric::kImage) {
      for (const Entry* e = v.entries; e != v.entries_end; ++e)
        cov += static_cast<double>(e->count) * ri[e->parent] * rj[e->child];
    } else {
      // D(x, y): the distance between the interpolated parent's and the child's colour.
      for (const Entry* e = v.entries; e != v.entries_end; ++e)
        cov += static_cast<double>(e->count) * tables.row(e->parent)[e->child];
      if (metric == ErrorMetric::kImageDe) {
        const uint64_t voxels = std::max<uint64_t>(v.valid_voxels, 1);
        out->pair_error[j] = out->covariance[j] = cov / static_cast<double>(voxels);
        out->luminance[j] = out->contrast[j] = 1;
        continue;
      }
    }
    for (const Bin* b = v.marginal; b != v.marginal_end; ++b) {
      const double d = ri[b->level];
      var_i += static_cast<double>(b->count) * d * d;
    }
    for (const Bin* b = v.hist; b != v.hist_end; ++b) {
      const double d = rj[b->level];
      var_j += static_cast<double>(b->count) * d * d;
    }
    const PairTerms t = image_pair_error(cov, var_i, var_j, v.valid_voxels,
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
