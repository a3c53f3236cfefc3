#include "storage/errors.h"

#include <unistd.h>

#include <algorithm>
#include <exception>
#include <atomic>
#include <cmath>
#include <condition_variable>
#include <list>
#include <mutex>
#include <thread>
#include <unordered_map>

#include "storage/enum_names.h"
#include "storage/parallel.h"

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
  // Counts in parts of at most kMaxPart (Entry, Bin): `add(part)` for each.
  auto in_parts = [](uint64_t count, auto&& add) {
    for (; count > 0; count -= std::min<uint64_t>(count, kMaxPart))
      add(static_cast<uint16_t>(std::min<uint64_t>(count, kMaxPart)));
  };
  auto add_bin = [&](std::vector<Bin>* bins, uint32_t level, uint64_t count) {
    in_parts(count, [&](uint16_t part) { bins->push_back({static_cast<uint16_t>(level), part}); });
  };
  for (uint32_t x = 0; x < 256; ++x) add_bin(&out->hist, x, histogram.count[x]);
  // The correspondence table (Eqn 7) and its parent marginal (the parent side of Eqn 8).
  if (id.level() > 0) {
    if (corr == nullptr) return Status::Internal(id.ToString() + ": no correspondence table");
    std::array<uint64_t, 256> parent_marginal{}, child_marginal{};
    for (const CorrEntry& e : corr->entries) {
      if (e.count == 0) continue;
      in_parts(e.count, [&](uint16_t part) { out->entries.push_back({e.parent, e.child, part}); });
      parent_marginal[e.parent] += e.count;
      child_marginal[e.child] += e.count;
    }
    for (uint32_t x = 0; x < 256; ++x) {
      if (child_marginal[x] != histogram.count[x])
        return Status::Corruption(id.ToString() + ": correspondence table's child marginal (" +
                                  std::to_string(child_marginal[x]) + ") differs from the "
                                  "histogram (" + std::to_string(histogram.count[x]) +
                                  ") at level " + std::to_string(x));
      add_bin(&out->marginal, x, parent_marginal[x]);
    }
  }
  return Status::Ok();
}

Status ErrorModel::add_node(SummaryBuilder& b, NodeId id, const NodeRecord& record, const Histogram& histogram,
                            const CorrTable* corr) {
  RETURN_IF_ERROR(b.add(id, record));
  records_.push_back(record);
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

void ErrorModel::own_summary(std::vector<SummaryEntry> entries, bool exact_ranges) {
  owned_summary_ = std::move(entries);
  owned_summary_.shrink_to_fit();
  summary_map_.reset();
  summary_ = owned_summary_.data();
  count_ = static_cast<int64_t>(owned_summary_.size());
  exact_ranges_ = exact_ranges;
}

Status ErrorModel::finish(SummaryBuilder& b, const Layout& layout) {
  leaf_level_ = layout.leaf_level();
  RETURN_IF_ERROR(b.finish());
  const bool exact = b.exact_ranges();
  own_summary(b.take(), exact);
  entries_.shrink_to_fit();
  marginal_bins_.shrink_to_fit();
  hist_bins_.shrink_to_fit();
  return Status::Ok();
}

Result<ErrorModel> ErrorModel::Load(const Store& store, ErrorOptions options) {
  ErrorModel m;
  m.options_ = options;
  m.quantizer_ = store.meta().quantizer;
  m.records_.reserve(store.layout().node_count());
  SummaryBuilder b(store.layout(), m.quantizer_);
  Status st = store.for_each_node([&](NodeId id, const NodeRecord& r) -> Status {
    ASSIGN_OR_RETURN(Histogram h, store.histogram(id));
    if (id.level() == 0) return m.add_node(b, id, r, h, nullptr);
    ASSIGN_OR_RETURN(CorrTable t, store.correspondence(id));
    return m.add_node(b, id, r, h, &t);
  });
  if (st.ok()) st = m.finish(b, store.layout());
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
    int64_t pass = 0;  // the pass that last used it
  };
  mutable std::mutex mu;
  // `limit` grows towards `max_limit` while one pass needs more than it holds (see Open).
  int64_t limit = 0, max_limit = 0, bytes = 0, pass = 0;
  std::unordered_map<int32_t, Slot> slots;
  std::list<int32_t> ages;  // most recently used first
  Status status;
  Status tables_damage;  // the first chunk of the tables file that failed its check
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
  owned_summary_ = o.owned_summary_;
  summary_map_ = o.summary_map_;
  summary_ = summary_map_ ? summary_map_->entries() : owned_summary_.data();
  count_ = o.count_;
  summary_status_ = o.summary_status_;
  tables_map_ = o.tables_map_;
  tables_status_ = o.tables_status_;
  records_ = o.records_;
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
    cache_->max_limit = o.cache_->max_limit;
  }
  return *this;
}

Result<ErrorModel> ErrorModel::Open(const Store& store, ErrorOptions options, int64_t cache_bytes,
                                    SummarySource source, int64_t cache_max_bytes) {
  ErrorModel m;
  m.options_ = options;
  m.quantizer_ = store.meta().quantizer;
  m.leaf_level_ = store.layout().leaf_level();
  if (source == SummarySource::kMapped) {
    auto map = SummaryMap::Open(store.path(), store.header_checksum(), store.layout().node_count());
    if (map.ok()) {
      m.summary_map_ = std::shared_ptr<const SummaryMap>(std::move(*map));
      m.summary_ = m.summary_map_->entries();
      m.count_ = m.summary_map_->size();
      m.exact_ranges_ = m.summary_map_->exact_ranges();
    } else if (!map.status().IsNotFound()) {
      m.summary_status_ = map.status();  // derived data: the record pass instead
    }
  }
  if (!m.summary_map_) {
    ASSIGN_OR_RETURN(BuiltSummary b, BuildSummary(store));
    m.own_summary(std::move(b.entries), b.exact_ranges);
  }
  if (source == SummarySource::kMapped) {
    auto tables = TablesMap::Open(store.path(), store.header_checksum(), m.count_);
    if (tables.ok()) {
      m.tables_map_ = std::shared_ptr<const TablesMap>(std::move(*tables));
    } else if (!tables.status().IsNotFound()) {
      m.tables_status_ = tables.status();  // derived data: the store's tables instead
    }
  }
  m.store_ = &store;
  m.cache_ = std::make_unique<Cache>();
  m.cache_->limit = std::max<int64_t>(cache_bytes, 0);
  m.cache_->max_limit = std::max(m.cache_->limit, cache_max_bytes);
  // The record pass read every record once.
  if (!m.summary_map_) m.cache_->stats.record_reads = m.count_;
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

Status ErrorModel::tables_status() const {
  if (!tables_status_.ok() || !cache_) return tables_status_;
  std::lock_guard<std::mutex> lock(cache_->mu);
  return cache_->tables_damage;
}

void ErrorModel::note_tables_damage(const std::string& why) const {
  if (why.empty() || !cache_) return;
  std::lock_guard<std::mutex> lock(cache_->mu);
  if (cache_->tables_damage.ok()) cache_->tables_damage = Status::Corruption(why);
}

ErrorModel::CacheStats ErrorModel::cache_stats() const {
  if (!cache_) return {};
  std::lock_guard<std::mutex> lock(cache_->mu);
  CacheStats s = cache_->stats;
  s.limit_bytes = cache_->limit;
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
  if (tables_map_) {
    NodeTablesRef r;
    std::string why;
    if (tables_map_->node(i, &r, &why)) {
      v.mse = summary_[i].mse;
      v.snrmse = summary_[i].snrmse;
      v.valid_voxels = r.valid_voxels;
      if (tables) {
        v.entries = r.cells, v.entries_end = r.cells_end;
        v.marginal = r.marginal, v.marginal_end = r.marginal_end;
        v.hist = r.hist, v.hist_end = r.hist_end;
      }
      return v;
    }
    // A damaged chunk: its nodes are read from the store, as without the file.
    note_tables_damage(why);
  }
  Cache& c = *cache_;
  std::shared_ptr<Cache::Node> node;
  {
    std::lock_guard<std::mutex> lock(c.mu);
    auto it = c.slots.find(static_cast<int32_t>(i));
    if (it != c.slots.end() && (!tables || it->second.node->has_tables)) {
      c.ages.splice(c.ages.begin(), c.ages, it->second.age);
      it->second.pass = c.pass;
      node = it->second.node;
    }
  }
  if (!node) {
    // Read outside the lock (LMDB reads are concurrent), then insert.
    node = std::make_shared<Cache::Node>();
    const NodeId id(summary_[i].id);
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
    c.slots.emplace(static_cast<int32_t>(i), Cache::Slot{node, c.ages.begin(), c.pass});
    c.bytes += node->bytes();
    while (c.bytes > c.limit && c.ages.size() > 1) {
      const int32_t old = c.ages.back();
      auto o = c.slots.find(old);
      if (o->second.pass == c.pass) {
        // The least recent was used by this pass: the pass's tables do not fit, and LRU
        // over a cyclic pass would miss on every table of the next one. Grow instead; at
        // the cap keep what this pass holds and do not cache the newest (the view holds it):
        // the next pass then misses only on the tables past the cap.
        if (c.limit < c.max_limit) {
          c.limit = std::min(c.max_limit, std::max(2 * c.limit, c.bytes));
          continue;
        }
        auto newest = c.slots.find(static_cast<int32_t>(i));
        c.bytes -= newest->second.node->bytes();
        c.slots.erase(newest);
        c.ages.pop_front();
        break;
      }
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

Result<ErrorModel> ErrorModel::OpenCapped(const Store& store, int64_t cache_max_bytes) {
  return Open(store, {}, int64_t{16} << 20, SummarySource::kMapped,
              cache_max_bytes > 0 ? cache_max_bytes : DefaultCacheMaxBytes());
}

int64_t ErrorModel::DefaultCacheMaxBytes() {
  const long pages = sysconf(_SC_PHYS_PAGES), page = sysconf(_SC_PAGESIZE);
  const int64_t gib = int64_t{1} << 30;
  return pages > 0 && page > 0 ? std::min(4 * gib, static_cast<int64_t>(pages) * page / 8) : gib;
}

void ErrorModel::begin_pass() const {
  if (!cache_) return;
  std::lock_guard<std::mutex> lock(cache_->mu);
  ++cache_->pass;
}

void ErrorModel::read_tables_into_cache(const std::vector<int32_t>& ids, const std::atomic<bool>* cancel,
                                        int threads) const {
  if (resident() || tables_map_) return;  // nothing to read: the tables are in memory or mapped
  auto stopped = [cancel] { return cancel != nullptr && cancel->load(std::memory_order_relaxed); };
  // An exception (an allocation that fails) is noted as a read error, and the warm-up stops.
  const std::string thrown = for_chunks(static_cast<int64_t>(ids.size()), 256, threads, [&](int64_t b, int64_t e) {
    for (int64_t k = b; k < e; ++k) {
      if (stopped()) return false;
      (void)view(ids[static_cast<size_t>(k)], true);
    }
    return true;
  });
  if (!thrown.empty()) note_error(Status::Internal("reading tables into the cache: " + thrown));
}

int ErrorModel::PassThreads() {
  const unsigned h = std::thread::hardware_concurrency();
  return static_cast<int>(std::clamp(h == 0 ? 1u : h, 1u, 8u));
}

Status ErrorModel::for_each_view(bool tables, const std::function<Status(int64_t, const NodeView&)>& fn,
                                 const std::function<bool(int64_t)>& skip, int threads) const {
  const int64_t n = node_count();
  if (resident()) {
    for (int64_t i = 0; i < n; ++i) {
      if (!skip || !skip(i)) RETURN_IF_ERROR(fn(i, view(i, tables)));
    }
    return Status::Ok();
  }
  if (!tables) {
    // The records alone: one cursor pass, in key order (= index order).
    int64_t i = 0;
    return store_->for_each_node([&](NodeId id, const NodeRecord& r) -> Status {
      if (skip && i < n && skip(i)) {
        ++i;
        return Status::Ok();
      }
      if (i % kDropEvery == kDropEvery - 1) store_->drop_mapped_pages();
      if (i >= n || summary_[i].id != id.raw()) return Status::Corruption("the node records changed while read");
      NodeView v;
      v.mse = r.mse;
      v.snrmse = r.snrmse;
      v.valid_voxels = r.valid_voxels;
      return fn(i++, v);
    });
  }
  // Node i read and decoded into t (each thread its own), then passed to fn.
  auto one = [&](int64_t i, Tables* t, int64_t* reads) -> Status {
    if (skip && skip(i)) return Status::Ok();
    if (tables_map_) return fn(i, view(i, true));  // decoded already: the file's
    const NodeId id(summary_[i].id);
    NodeView v;
    Histogram h;
    std::optional<CorrTable> c;
    ++*reads;
    RETURN_IF_ERROR(read_node(*store_, id, true, &v.mse, &v.snrmse, &v.valid_voxels, &h, &c));
    RETURN_IF_ERROR(make_tables(id, v.valid_voxels, h, c ? &*c : nullptr, t));
    v.point_at(*t);
    return fn(i, v);
  };
  // Each chunk (at most kDropEvery nodes) its own tables, and the store's pages it read
  // dropped at its end; the first failure by node index is returned.
  static_assert(kDropEvery == 1024, "a chunk of the pass reads at most kDropEvery nodes");
  std::mutex mu;
  Status first;
  int64_t first_at = n;
  const std::string thrown = for_chunks(n, kDropEvery, threads, [&](int64_t b, int64_t e) {
    Tables t;
    int64_t reads = 0;
    for (int64_t i = b; i < e; ++i) {
      Status st = one(i, &t, &reads);
      if (!st.ok()) {
        std::lock_guard<std::mutex> lock(mu);
        if (i < first_at) first = std::move(st), first_at = i;
        return false;
      }
    }
    if (reads > 0) store_->drop_mapped_pages();
    return true;
  });
  if (!thrown.empty() && first.ok()) return Status::Internal("the bounds' pass: " + thrown);
  return first;
}

const float* ErrorModel::stored_bounds(ErrorMetric metric, int per_node) const {
  if (!tables_map_) return nullptr;
  std::string why;
  const float* b = tables_map_->bounds(static_cast<uint32_t>(metric), static_cast<uint32_t>(per_node), &why);
  note_tables_damage(why);
  return b;
}

Status ErrorModel::WriteTablesFile(
    const Store& store, int threads, const std::function<void(int64_t, int64_t)>& progress,
    const std::function<void(const ErrorModel&, int64_t, const NodeView&)>& each,
    const std::function<Status(const ErrorModel&, TablesFileWriter&)>& finish) {
  // The ids in key order: the summary (mapped, or one pass over the records).
  ASSIGN_OR_RETURN(ErrorModel m, Open(store, {}, 0, SummarySource::kMapped));
  const int64_t n = m.node_count();
  ASSIGN_OR_RETURN(auto writer, TablesFileWriter::Create(store.path(), store.header_checksum(), n));
  const int64_t chunks = (n + kTablesChunkNodes - 1) / kTablesChunkNodes;
  threads = std::max(1, threads);
  // Workers decode chunks (each its nodes' tables) at most 2 × threads ahead of the chunk
  // being written; this thread writes them in order.
  struct Decoded {
    std::vector<Tables> tables;
    std::vector<NodeTablesRef> refs;
  };
  std::mutex mu;
  std::condition_variable cv;
  std::unordered_map<int64_t, std::unique_ptr<Decoded>> done;
  int64_t next = 0, written = 0;
  Status failure;
  bool stop = false;
  auto decode = [&](int64_t c, Decoded* d, int64_t* reads) -> Status {
    const int64_t first = c * kTablesChunkNodes, k = std::min<int64_t>(kTablesChunkNodes, n - first);
    d->tables.resize(static_cast<size_t>(k));
    d->refs.resize(static_cast<size_t>(k));
    for (int64_t j = 0; j < k; ++j) {
      const NodeId id(m.summary_[first + j].id);
      double mse = 0, snrmse = 0;
      uint64_t valid = 0;
      Histogram h;
      std::optional<CorrTable> t;
      if (++*reads % kDropEvery == 0) store.drop_mapped_pages();
      RETURN_IF_ERROR(read_node(store, id, true, &mse, &snrmse, &valid, &h, &t));
      Tables& tb = d->tables[static_cast<size_t>(j)];
      RETURN_IF_ERROR(make_tables(id, valid, h, t ? &*t : nullptr, &tb));
      if (each) {
        NodeView v;
        v.mse = mse, v.snrmse = snrmse, v.valid_voxels = valid;
        v.point_at(tb);
        each(m, first + j, v);
      }
      NodeTablesRef& r = d->refs[static_cast<size_t>(j)];
      r.valid_voxels = valid;
      r.cells = tb.entries.data(), r.cells_end = r.cells + tb.entries.size();
      r.marginal = tb.marginal.data(), r.marginal_end = r.marginal + tb.marginal.size();
      r.hist = tb.hist.data(), r.hist_end = r.hist + tb.hist.size();
    }
    return Status::Ok();
  };
  auto work = [&] {
    int64_t reads = 0;
    for (;;) {
      int64_t c;
      {
        std::unique_lock<std::mutex> lock(mu);
        cv.wait(lock, [&] { return stop || next >= chunks || next < written + 2 * threads; });
        if (stop || next >= chunks) return;
        c = next++;
      }
      auto d = std::make_unique<Decoded>();
      Status st;
      // An exception (an allocation that fails) must not escape a thread: it becomes the status.
      try {
        st = decode(c, d.get(), &reads);
      } catch (const std::exception& e) {
        st = Status::Internal(std::string("decoding the tables: ") + e.what());
      }
      std::lock_guard<std::mutex> lock(mu);
      if (!st.ok()) {
        if (failure.ok()) failure = st.WithContext(store.path());
        stop = true;
      } else {
        done.emplace(c, std::move(d));
      }
      cv.notify_all();
    }
  };
  std::vector<std::thread> pool;
  for (int k = 0; k < threads; ++k) pool.emplace_back(work);
  Status st;
  for (int64_t c = 0; c < chunks && st.ok(); ++c) {
    std::unique_ptr<Decoded> d;
    {
      std::unique_lock<std::mutex> lock(mu);
      cv.wait(lock, [&] { return stop || done.count(c) > 0; });
      if (done.count(c) == 0) break;  // a worker failed
      d = std::move(done[c]);
      done.erase(c);
    }
    st = writer->add_chunk(d->refs);
    {
      std::lock_guard<std::mutex> lock(mu);
      ++written;
      if (!st.ok()) stop = true;
    }
    cv.notify_all();
    if (progress) progress(std::min(n, (c + 1) * kTablesChunkNodes), n);
  }
  {
    std::lock_guard<std::mutex> lock(mu);
    stop = true;
  }
  cv.notify_all();
  for (std::thread& th : pool) th.join();
  RETURN_IF_ERROR(failure);
  RETURN_IF_ERROR(st);
  if (finish) RETURN_IF_ERROR(finish(m, *writer));
  return writer->finish();
}

Result<ErrorModel> ErrorModel::FromTables(const Layout& layout, const Quantizer& quantizer,
                                          std::vector<NodeTables> nodes, ErrorOptions options) {
  std::sort(nodes.begin(), nodes.end(),
            [](const NodeTables& a, const NodeTables& b) { return a.id < b.id; });
  ErrorModel m;
  m.options_ = options;
  m.quantizer_ = quantizer;
  SummaryBuilder b(layout, quantizer);
  for (const NodeTables& t : nodes) RETURN_IF_ERROR(m.add_node(b, t.id, t.record, t.histogram, &t.correspondence));
  RETURN_IF_ERROR(m.finish(b, layout));
  return m;
}

namespace {
// The first entry of [begin, end) whose id is not below raw.
const SummaryEntry* lower_bound_id(const SummaryEntry* begin, const SummaryEntry* end, uint64_t raw) {
  return std::lower_bound(begin, end, raw, [](const SummaryEntry& e, uint64_t v) { return e.id < v; });
}
}  // namespace

int64_t ErrorModel::index_of(NodeId id) const {
  const SummaryEntry* end = summary_ + count_;
  const SummaryEntry* it = lower_bound_id(summary_, end, id.raw());
  return it != end && it->id == id.raw() ? it - summary_ : -1;
}

int ErrorModel::children(int64_t index, int32_t out[8]) const {
  const uint64_t id = summary_[index].id;
  const int level = NodeId(id).level();
  if (level == leaf_level_) return 0;
  constexpr uint64_t kMorton = (uint64_t{1} << 58) - 1;
  const uint64_t first = (static_cast<uint64_t>(level + 1) << 58) | ((id & kMorton) << 3);
  const uint64_t last = first | 7;
  const SummaryEntry* end = summary_ + count_;
  int count = 0;
  for (const SummaryEntry* it = lower_bound_id(summary_ + index + 1, end, first); it != end && it->id <= last; ++it)
    out[count++] = static_cast<int32_t>(it - summary_);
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
  return bytes(owned_summary_) + bytes(records_) +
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
    const int32_t p = summary_[i].parent;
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

namespace {

// Σ term(x) over [begin, end) in four interleaved partial sums, added as (s0 + s1) + (s2 + s3).
template <typename T, typename Term>
double sum4(const T* begin, const T* end, Term term) {
  double s0 = 0, s1 = 0, s2 = 0, s3 = 0;
  const T* p = begin;
  for (; end - p >= 4; p += 4) {
    s0 += term(p[0]);
    s1 += term(p[1]);
    s2 += term(p[2]);
    s3 += term(p[3]);
  }
  if (p != end) s0 += term(*p++);
  if (p != end) s1 += term(*p++);
  if (p != end) s2 += term(*p++);
  return (s0 + s1) + (s2 + s3);
}

}  // namespace

void ErrorModel::pair_sums(ErrorMetric metric, const NodeView& v, const ColourTables& tables, const double* ri,
                           const double* rj, double* cov, double* var_i, double* var_j) {
  if (metric == ErrorMetric::kImage) {
    *cov = sum4(v.entries, v.entries_end,
                [&](const Entry& e) { return static_cast<double>(e.count) * ri[e.parent] * rj[e.child]; });
  } else {
    // D(x, y): the distance between the interpolated parent's and the child's colour.
    const double* d = tables.d.data();
    *cov = sum4(v.entries, v.entries_end, [&](const Entry& e) {
      return static_cast<double>(e.count) * d[static_cast<size_t>(e.parent) * 256 + e.child];
    });
    if (metric == ErrorMetric::kImageDe) return;
  }
  *var_i = sum4(v.marginal, v.marginal_end, [&](const Bin& b) {
    const double x = ri[b.level];
    return static_cast<double>(b.count) * x * x;
  });
  *var_j = sum4(v.hist, v.hist_end, [&](const Bin& b) {
    const double x = rj[b.level];
    return static_cast<double>(b.count) * x * x;
  });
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
    out->emission[i] = tables.magnitude[mean_level(i)];
    out->histogram_emission[i] = histogram_mean(i, tables.magnitude);
    out->histogram_opacity[i] = histogram_mean(i, tables.opacity);
  }

  for (int64_t j = 0; j < n; ++j) {
    const int32_t p = summary_[j].parent;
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
    const double* ri = tables.row(mean_level(p));
    const double* rj = tables.row(mean_level(j));
    double cov = 0, var_i = 0, var_j = 0;
    pair_sums(metric, v, tables, ri, rj, &cov, &var_i, &var_j);
    if (metric == ErrorMetric::kImageDe) {
      const uint64_t voxels = std::max<uint64_t>(v.valid_voxels, 1);
      out->pair_error[j] = out->covariance[j] = cov / static_cast<double>(voxels);
      out->luminance[j] = out->contrast[j] = 1;
      continue;
    }
    const PairTerms t = image_pair_error(cov, var_i, var_j, v.valid_voxels,
                                         tables.magnitude[mean_level(p)],
                                         tables.magnitude[mean_level(j)], options_);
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
