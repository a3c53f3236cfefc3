// Multiresolution errors of a store's wavelet tree for a transfer function (docs/PAPER.md §2,
// §4, §5): the image-based error of Eqns 6-10 computed from the summary tables, or the
// data-space MSE / SNRMSE the import stored, aggregated up the tree by Eqn 1 and
// normalised to [0, 1]; per node also |CIELUV(c(m)·α(m))|, the emission factor of Eqn 5.
//
//   ErrorModel::Load(store)      once: every node record, histogram and correspondence
//                                table, into compact arrays (dense node index): the
//                                eager pass (compute) and the tools that need every node
//   ErrorModel::Open(store)      a viewer's model (issue 21): the store's per-node summary
//                                mapped (storage/node_summary.h; 56 bytes a node on disk,
//                                resident only where the cut reads), every record and table
//                                read from the store when a lazy pass first asks for it, into
//                                a bounded cache (LazyErrors; compute() needs Load)
//   model.compute(tf, metric, &out)   per transfer-function change: rebuilds the global
//                                tables F and D (ColourTables), then e_ij for every
//                                parent-child pair from its tables, then Eqn 1.
//
// The readings of the paper this code had to choose are in docs/ERRORS.md. In short, for
// the pair (parent i, child j) over the child's N valid voxels k, with the colour of a
// level F[x] = CIELUV(c(x)α(x)) sampled at Quantizer::level_value(x):
//   d_i(x) = ΔE(F[x], F[q(m_i)]),  d_j(x) = ΔE(F[x], F[q(m_j)])        (Eqn 9; D rows)
//   σ̃_ij  = Σ_(x,y) C(x,y) d_i(x) d_j(y) / (N-1)                       (Eqn 7; C, D)
//   σ̃_i²  = Σ_x C_parent(x) d_i(x)² / (N-1),  σ̃_j² = Σ_y H_j(y) d_j(y)² / (N-1)   (Eqn 8)
//   m̃     = |F[q(m)]|                                                   (Eqn 6, Eqn 5)
//   e_ij  = σ̃_ij · (m̃_i² + m̃_j² + C1)/(2 m̃_i m̃_j + C1)
//                 · (σ̃_i² + σ̃_j² + C2)/(2 σ̃_i σ̃_j + C2)                  (Eqn 6)
// where C(x,y) is the correspondence table (parent interpolated at the child voxel, child
// value), C_parent its parent marginal, H_j the child's histogram (= C's child marginal),
// m the node record's mean and q the store's quantiser.
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "storage/colour.h"
#include "storage/node_summary.h"
#include "storage/node_id.h"
#include "storage/quantizer.h"
#include "storage/status.h"
#include "storage/store.h"
#include "storage/tables_file.h"
#include "storage/tf_tables.h"
#include "storage/transfer_function.h"

namespace voltree {

// The per-pair error e_ij (issue 14: the readings of Eqns 6-9 as choices):
//   kImage    Eqn 6 as written above (σ̃_ij from d_i(x) d_j(y))
//   kImageCd  Eqn 6 with σ̃_ij = Σ_(x,y) C(x,y) D(x,y) / (N-1): the colour distance between
//             each child voxel and the interpolated parent, what "σ̃_ij ← C, D" suggests
//   kImageDe  e_ij = Σ_(x,y) C(x,y) D(x,y) / N alone: the mean ΔE between the child's
//             voxels and the parent interpolated at them (no SSIM factors)
//   kMse, kSnrmse   the data-space errors the import stored
enum class ErrorMetric { kImage, kMse, kSnrmse, kImageCd, kImageDe };
constexpr int kErrorMetricCount = 5;
// "image", "mse", "snrmse", "image-cd", "image-de"
const char* error_metric_name(ErrorMetric m);
std::optional<ErrorMetric> parse_error_metric(std::string_view s);
// Whether the metric is one of the image-space readings (needs F and D).
inline bool is_image_metric(ErrorMetric m) {
  return m == ErrorMetric::kImage || m == ErrorMetric::kImageCd || m == ErrorMetric::kImageDe;
}

// Constants of the error. Defaults: see docs/ERRORS.md.
struct ErrorOptions {
  // C of Eqn 1: the multiresolution error of a leaf, in the metric's raw units. The
  // import uses the same value for the stored mse_error / snrmse_error.
  double leaf_error = 0;
  // C1, C2 of Eqn 6: SSIM's (K1 L)², (K2 L)² with K1 = 0.01, K2 = 0.03 and L = 100, the
  // range of CIELUV L*.
  double c1 = 1.0;
  double c2 = 9.0;
};

// The global tables of §5 for one transfer function on one quantiser.
//   F[x]: CIELUV colour of the opacity-weighted TF at level x (256 entries)
//   D(x, y) = ΔE(F[x], F[y]) for the 32640 pairs x < y, held mirrored as a dense 256x256
//   row-major matrix (D(x, x) = 0) so that a row is one contiguous lookup table.
struct ColourTables {
  std::array<Luv, 256> f{};
  std::array<double, 256> magnitude{};  // |F[x]|
  std::array<double, 256> opacity{};    // α at level x (the TF's, per sample)
  std::vector<double> d;                // 65536 entries once built
  // Rebuilds both tables from the shared sampled TF (F[x] = CIELUV of
  // TfTables::sample(level value), the renderer's lookup). Allocates only on the first call.
  void build(const TfTables& tf, const Quantizer& q);
  // The same through TfTables::Build(tf).
  void build(const TransferFunction& tf, const Quantizer& q);
  const double* row(int x) const { return d.data() + static_cast<size_t>(x) * 256; }
  // The packed index of the pair x < y among the 32640 (row-major upper triangle).
  static int pair_index(int x, int y) { return x * 255 - x * (x - 1) / 2 + (y - x - 1); }
};

// Per-node results, indexed by the model's dense node index.
struct NodeErrors {
  ErrorMetric metric = ErrorMetric::kImage;
  std::vector<double> error;       // normalised multiresolution error e, in [0, 1]
  std::vector<double> raw_error;   // Eqn 1 before normalisation (metric units)
  std::vector<double> emission;    // |CIELUV(c(m)α(m))| (Eqn 5), for every metric
  // Σ_x H(x)|F[x]| / N over the node's histogram: the mean emission of its voxels rather
  // than the emission of its mean (LodMetric::kImageHistogram; docs/RESULTS.md says why).
  std::vector<double> histogram_emission;
  // Σ_x H(x) α(x) / N: the mean opacity of the node's voxels (the thickness reading
  // "opacity" of the LOD: 1 - (1 - ᾱ)^t, render/lod.h).
  std::vector<double> histogram_opacity;
  std::vector<double> pair_error;  // e_ij between this node (the child) and its parent; root 0
  // Image metrics only (else left empty): the factors of Eqn 6 per pair, by child index
  // (kImageDe: covariance = the mean ΔE, luminance = contrast = 1).
  std::vector<double> covariance, luminance, contrast;
  double normaliser = 1;           // raw_error / normaliser = error
  ColourTables tables;             // F and D of the last image-metric compute
};

// The summary tables of a store, resident (Load, FromTables) or read on demand (Open).
// Immutable after Load; compute() is const and thread-safe given distinct `out` objects. A
// store-backed model's cache is guarded by a mutex; it reads through `store`, which must
// outlive it.
class ErrorModel {
 public:
  ErrorModel();
  ~ErrorModel();
  ErrorModel(ErrorModel&&) noexcept;
  ErrorModel& operator=(ErrorModel&&) noexcept;
  // A copy of a store-backed model starts with an empty cache of the same bound.
  ErrorModel(const ErrorModel& o);
  ErrorModel& operator=(const ErrorModel& o);
  // Reads every node record, histogram and correspondence table. Errors: what the store
  // reports (Corruption for a bad checksum), and Corruption when tables disagree with the
  // records (totals different from the valid voxel count).
  static Result<ErrorModel> Load(const Store& store, ErrorOptions options = {});

  // Store-backed (issue 21): the per-node summary that the selection needs for any node it
  // may reach (SummaryEntry, storage/node_summary.h: id, parent, quantised mean, subtree
  // range, the data-space pair errors and the TF-independent parts of LazyErrors'
  // bounds), 56 bytes a node. With
  // kMapped and a store that has its summary file, the file is mapped read-only: Open
  // reads no node record (cache_stats().record_reads stays 0) and the resident memory is
  // the pages the refinement reads. Without one (stores imported before it; `voltree
  // summarize` adds it), or with kRecordPass, one pass over the node records builds the
  // same entries into memory. Records (mse, snrmse, valid voxels) and the histogram and
  // correspondence table of a node are read from the store when a lazy pass first asks
  // for them, and kept in a cache of `cache_bytes` (least recently used out). A pass (one
  // TF or metric of LazyErrors: begin_pass) whose tables do not fit grows the cache, up to
  // `cache_max_bytes`, rather than evicting tables the same pass read: the image errors'
  // Eqn 1 re-reads the same tables on every TF edit, and LRU over a cyclic working set
  // larger than the cache misses on all of them (docs/BENCHMARKS.md: rm 1024³, 1.66 s a
  // TF drag at 16 MiB, 0.03 s at the 110 MiB it grows to). The data-space errors read no
  // table (the summary holds their bounds); the cache stays small for them. The
  // checks of Load are made on each table as it is read; a failure is kept (status()).
  // A summary file that fails its checks is not used (the record pass instead);
  // summary_status() says why.
  enum class SummarySource { kMapped, kRecordPass };
  static Result<ErrorModel> Open(const Store& store, ErrorOptions options = {},
                                 int64_t cache_bytes = int64_t{16} << 20,
                                 SummarySource source = SummarySource::kMapped,
                                 int64_t cache_max_bytes = DefaultCacheMaxBytes());
  // Open with the default sizes but the cap of the cache's growth (0: the default below).
  static Result<ErrorModel> OpenCapped(const Store& store, int64_t cache_max_bytes);
  // The cap of the cache's growth: 4 GiB, or an eighth of the machine's memory when less
  // (at 2.4 M nodes one TF's tables are 2.3 GiB: under a 1 GiB cap an edit took 30 s,
  // 1 s once they fit; docs/BENCHMARKS.md).
  static int64_t DefaultCacheMaxBytes();
  // A new pass over the errors begins (LazyErrors: a TF or metric change): tables the
  // previous passes read may be evicted for this one's.
  void begin_pass() const;
  // Store-backed: reads the tables of nodes `ids` (dense indices) into the cache, as a pass
  // that reads them would, on `threads` threads (chunks of consecutive ids; each table read
  // once), stopping soon once *cancel is true (may be null). For threads beside the ones
  // that compute (the cache is locked; tables are decoded outside the lock). A table that
  // cannot be read is noted in status(), as when a pass reads it. Resident: nothing to do.
  void read_tables_into_cache(const std::vector<int32_t>& ids, const std::atomic<bool>* cancel,
                              int threads = 1) const;
  // The threads of a pass over many tables (LazyErrors' bounds, the cache's warm-up): the
  // machine's cores, up to 8.
  static int PassThreads();
  // Whether the summary is the store's file, mapped (else built in memory).
  bool summary_mapped() const { return summary_map_ != nullptr; }
  // Store-backed: whether the store's decoded tables file (storage/tables_file.h) is mapped:
  // then the tables are read from it, not decoded from the store into the cache (a chunk
  // that fails its check is read from the store). Open maps it when the store has one that
  // matches its header; tables_status() says why one that is there was not used, or the
  // first chunk that failed its check (Ok otherwise: a damaged derived file costs time,
  // never a wrong error).
  bool tables_mapped() const { return tables_map_ != nullptr; }
  int64_t tables_file_bytes() const { return tables_map_ ? tables_map_->file_bytes() : 0; }
  Status tables_status() const;
  // The stored bounds of an image metric (LazyErrors' X, `per_node` floats a node) when the
  // mapped tables file holds them; null otherwise (LazyErrors builds them by its pass).
  const float* stored_bounds(ErrorMetric metric, int per_node) const;
  // Open: why the summary file was not used (Ok when it was, or when none was asked for).
  const Status& summary_status() const { return summary_status_; }
  // The per-node summary, by dense index (node_count() entries).
  const SummaryEntry& summary(int64_t index) const { return summary_[index]; }
  // Whether every table is held (Load, FromTables): record() needs it.
  bool resident() const { return store_ == nullptr; }
  // Store-backed: the first error a table read met (Ok until then). A lazy pass that met
  // one went on with that node's tables empty; the caller reports it.
  Status status() const;
  // Store-backed: nodes whose record, and nodes whose tables, were read from the store
  // since Open (a node read again after it left the cache counts again; Open's record pass,
  // where the summary is not mapped, counts every record once); bytes cached now.
  struct CacheStats {
    int64_t record_reads = 0, table_reads = 0, cached_bytes = 0, cached_nodes = 0;
    int64_t limit_bytes = 0;  // the cache's bound now (grown from cache_bytes, see Open)
  };
  CacheStats cache_stats() const;

  // The same from tables held in memory (tests, tools that build tables themselves).
  // REQUIRES: one entry per node of `layout`; `correspondence` is ignored for the root.
  struct NodeTables {
    NodeId id;
    NodeRecord record;
    Histogram histogram;
    CorrTable correspondence;
  };
  static Result<ErrorModel> FromTables(const Layout& layout, const Quantizer& quantizer,
                                       std::vector<NodeTables> nodes, ErrorOptions options = {});

  // The errors for a transfer function (the TF matters to the image metric and to the
  // emission factor). Reuses `out`'s storage: no allocation after the first call.
  void compute(const TransferFunction& tf, ErrorMetric metric, NodeErrors* out) const;
  NodeErrors compute(const TransferFunction& tf, ErrorMetric metric) const;
  // The same from the shared sampled TF (the TransferFunction forms build it). Store-backed,
  // every table is read through the cache: correct, but the eager cost the lazy pass avoids.
  void compute(const TfTables& tf, ErrorMetric metric, NodeErrors* out) const;
  NodeErrors compute(const TfTables& tf, ErrorMetric metric) const;

  int64_t node_count() const { return count_; }
  NodeId node(int64_t index) const { return NodeId(summary_[index].id); }
  // The dense index of a node, or -1 when the store has no such node.
  int64_t index_of(NodeId n) const;
  int64_t parent_index(int64_t index) const { return summary_[index].parent; }  // -1 for the root
  // The children of a node (dense indices, ascending = octant order); returns how many. From
  // the ids alone: a node's children are the nodes of the next level whose Morton codes
  // are its own times 8 plus an octant, contiguous in key order (one binary search).
  int children(int64_t index, int32_t out[8]) const;
  // REQUIRES: resident().
  const NodeRecord& record(int64_t index) const { return records_[index]; }
  // The values any brick of the node's subtree could sample, apron included (issue 14):
  // every emptiness decision (LOD, TfTables::transparent) uses this, never record().min/max,
  // which for an inner node are of its averaged voxels and do not bound its descendants.
  // From the records when the store wrote them (NodeRecord::has_ranges); for older stores
  // computed at load, bottom-up, each brick bounded by the [min, max] of its node and its
  // 26 same-level neighbours (the apron's voxels lie in those tiles or replicate the node's
  // own edge): never narrower than the exact range, possibly wider.
  double subtree_min(int64_t index) const { return summary_[index].subtree_lo; }
  double subtree_max(int64_t index) const { return summary_[index].subtree_hi; }
  // Whether subtree_min/max are the exact ranges the import wrote.
  bool exact_ranges() const { return exact_ranges_; }
  bool is_leaf(int64_t index) const { return NodeId(summary_[index].id).level() == leaf_level_; }
  // The quantised mean of a node (level of the quantiser).
  uint8_t mean_level(int64_t index) const { return summary_[index].mean_level; }
  const Quantizer& quantizer() const { return quantizer_; }
  const ErrorOptions& options() const { return options_; }
  // Correspondence-table entries held in memory (non-zero cells, a cell past 65535 voxels in
  // parts: Entry), over all pairs (store-backed: 0).
  int64_t entry_count() const { return static_cast<int64_t>(entries_.size()); }
  // The arrays held (store-backed: the summary built in memory, or none when mapped, and
  // the cache).
  int64_t memory_bytes() const;

  // Shared with the voxel-by-voxel reference so both aggregate identically: Eqn 6 from
  // the sums of Eqns 7-8 (Σ n d_i d_j, Σ n d_i², Σ n d_j²) over n voxels.
  struct PairTerms { double covariance, luminance, contrast, error; };
  static PairTerms image_pair_error(double sum_cov, double sum_var_i, double sum_var_j,
                                    uint64_t voxels, double m_i, double m_j,
                                    const ErrorOptions& o);
  // Eqn 1 bottom-up over pair_error, then normalisation; fills raw_error, error, normaliser.
  void aggregate(NodeErrors* out) const;
  // The mean of per_level over node i's histogram (0 for a node with no valid voxel): the
  // histogram emission (per_level = |F|) and opacity (α) of the eager and the lazy errors.
  double histogram_mean(int64_t i, const std::array<double, 256>& per_level) const;

 private:
  friend class LazyErrors;  // the same sums for the nodes asked for (storage/lazy_errors.h)
  friend struct ErrorModelPassTest;  // for_each_view itself (tests/render/lazy_errors_test.cc)
  // Four bytes each, so that the tables an image error's edit sums take half the memory
  // (resident, and in the store-backed cache). A count past 65535 (blocks larger than 32³)
  // is held as several entries of the same cell: every sum takes them in turn, the eager
  // and the lazy pass alike.
  static constexpr uint32_t kMaxPart = 0xffff;
  using Entry = TableCell;  // one non-zero cell (or a part of its count) of a correspondence table
  using Bin = TableBin;     // one non-empty bin (or a part of its count) of a (sparse) histogram
  // One node's tables as compact arrays: its correspondence table with its parent and that
  // table's parent marginal (empty for the root), and its histogram.
  struct Tables {
    std::vector<Entry> entries;
    std::vector<Bin> marginal, hist;
    int64_t bytes() const;
  };
  // What the sums of a pair read of its child: the record's fields and the tables, pointing
  // into the resident arrays or into a cache entry (`keep` holds it while the view lives).
  struct NodeView {
    double mse = 0, snrmse = 0;
    uint64_t valid_voxels = 0;
    const Entry *entries = nullptr, *entries_end = nullptr;
    const Bin *marginal = nullptr, *marginal_end = nullptr;
    const Bin *hist = nullptr, *hist_end = nullptr;
    std::shared_ptr<const void> keep;
    void point_at(const Tables& t) {
      entries = t.entries.data(), entries_end = entries + t.entries.size();
      marginal = t.marginal.data(), marginal_end = marginal + t.marginal.size();
      hist = t.hist.data(), hist_end = hist + t.hist.size();
    }
  };
  // The sums of Eqns 7-8 of one pair (child view v, the rows of D of the parent's and the
  // child's mean level): Σ C d_i d_j (kImage) or Σ C D(x, y) (kImageCd, kImageDe) into *cov,
  // Σ C_parent d_i² and Σ H_j d_j² into *var_i, *var_j (not for kImageDe). The one code of
  // the eager and the lazy pass, so their sums are the same bits. Each sum runs in four
  // interleaved partial sums (term k into sum k mod 4, then (s0 + s1) + (s2 + s3)): one
  // chain of dependent additions waited ~4 cycles a cell.
  static void pair_sums(ErrorMetric metric, const NodeView& v, const ColourTables& tables, const double* ri,
                        const double* rj, double* cov, double* var_i, double* var_j);
  // Node i's record fields, and with `tables` its tables (else the table pointers are null).
  NodeView view(int64_t i, bool tables) const;
  // Writes STORE/tables (storage/tables_file.h; LazyErrors::WriteTablesFile is the public
  // form): every node's tables read from the store and decoded on `threads` threads, then
  // passed to `each` on the thread that decoded it (each node once, in no fixed order), and
  // written in key order; `finish` adds what follows the chunks. `progress` (may be null)
  // gets (nodes written, node count) after each chunk of 4096 nodes, from the calling thread.
  static Status WriteTablesFile(const Store& store, int threads,
                                const std::function<void(int64_t, int64_t)>& progress,
                                const std::function<void(const ErrorModel&, int64_t, const NodeView&)>& each,
                                const std::function<Status(const ErrorModel&, TablesFileWriter&)>& finish);
  // Every node's view in index order (store-backed: read from the store one by one, not
  // cached): the bounds of LazyErrors, built once per store and metric. With `skip`, the
  // nodes it is true for are neither read nor passed to fn. With `threads` > 1 (store-backed,
  // with tables), fn is called from that many threads at once, each node once, in no fixed
  // order; the first failure by node index is returned.
  Status for_each_view(bool tables, const std::function<Status(int64_t, const NodeView&)>& fn,
                       const std::function<bool(int64_t)>& skip = nullptr, int threads = 1) const;
  // The compact tables of one node, checked against its record as Load checks them.
  static Status make_tables(NodeId id, uint64_t valid_voxels, const Histogram& histogram,
                            const CorrTable* corr, Tables* out);

  // Load and FromTables: nodes are added in key order (their summary to `b`), then
  // finish() builds the summary (SummaryBuilder::finish) and keeps it.
  Status add_node(SummaryBuilder& b, NodeId id, const NodeRecord& record, const Histogram& histogram,
                  const CorrTable* correspondence);
  Status finish(SummaryBuilder& b, const Layout& layout);
  // Keeps entries built in memory as the summary.
  void own_summary(std::vector<SummaryEntry> entries, bool exact_ranges);
  struct Cache;  // store-backed: records and tables read on demand (errors.cc)
  // Keeps the first failure for status() (store-backed; a resident model has none to keep).
  void note_error(const Status& st) const;
  // Keeps the first failed check of the tables file for tables_status() (nothing when empty).
  void note_tables_damage(const std::string& why) const;

  ErrorOptions options_;
  Quantizer quantizer_;
  int leaf_level_ = 0;
  // The summary, sorted by id (= store key order: by level): owned_summary_'s or the
  // mapped file's entries.
  std::vector<SummaryEntry> owned_summary_;
  std::shared_ptr<const SummaryMap> summary_map_;
  std::shared_ptr<const TablesMap> tables_map_;  // the store's tables file, when used
  Status tables_status_;                         // why a tables file there was not used
  const SummaryEntry* summary_ = nullptr;
  int64_t count_ = 0;
  Status summary_status_;
  std::vector<NodeRecord> records_;
  bool exact_ranges_ = false;
  // Per node as a child: its correspondence table (entries_[entry_begin_[i] ..
  // entry_begin_[i+1])) and that table's parent marginal (bins_), and per node its
  // histogram (hist_bins_).
  std::vector<uint64_t> entry_begin_;
  std::vector<Entry> entries_;
  std::vector<uint64_t> marginal_begin_;
  std::vector<Bin> marginal_bins_;
  std::vector<uint64_t> hist_begin_;
  std::vector<Bin> hist_bins_;
  const Store* store_ = nullptr;  // store-backed (Open) when set
  std::unique_ptr<Cache> cache_;
};

}  // namespace voltree
