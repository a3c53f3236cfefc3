// The LMDB store of one volume (a directory, "NAME.voltree/"): meta, node records,
// wavelet coefficients and summary tables in named databases.
//
//   db "meta"  : "header" -> JSON (magic, format version, dims, type, ...), written last:
//                an import that did not finish leaves no header and the store won't open.
//   db "node"  : NodeId key -> NodeRecord (fixed little-endian layout, below)
//   db "coef"  : NodeId key -> zstd-coded detail coefficients (root: its voxels); format 2 also the apron
//   db "hist"  : NodeId key -> histogram (run-length coded, then zstd)
//   db "corr"  : child NodeId key -> correspondence table with its parent (zigzag RLE, then zstd)
//
//   file "summary" (beside data.mdb; storage/node_summary.h): the per-node summary a
//                viewer maps, 56 bytes a node, written by Finish before the header (or
//                added to an older store by `voltree summarize`); derived from the records.
//
// Every value carries an XXH3-64 checksum of its bytes (8 bytes, little-endian, first); a
// value whose checksum fails is reported as Status::Corruption, never handed out.
// Keys are NodeId::EncodeKey (level, then Morton order within a level).
//
// Thread-safety: a Store is read-only and safe to use from many threads at once; any
// number of processes may open the same store (LMDB readers). Only store.cc includes lmdb.h.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "storage/layout.h"
#include "storage/node_id.h"
#include "storage/quantizer.h"
#include "storage/status.h"
#include "storage/summary_tables.h"
#include "storage/orientation.h"
#include "storage/types.h"

namespace voltree {

inline constexpr char kStoreMagic[] = "voltree-store";
// 6: format 5 whose lossless details may be predicted (coefficient format 5, node_codec.cc:
// S+P prediction of each detail octant, chosen per node where it pays). Builds that read
// at most 5 refuse a format-6 store at open instead of failing on its nodes.
// 5: the values of up to 64 nodes in one LMDB value (a pack, storage/pack.h; db "pack"
// instead of node/coef/hist/corr), a child's histogram derived from its table; otherwise 4.
// 4: no apron stored (the Reconstructor assembles it from the neighbours), escaped
// sections (codec.h); 3: the same with sparse sections; 2: apron stored, sparse sections.
// This build writes 6 (and 2 with --store-apron) and reads 2 to 6; format 1 (dense byte
// planes) is refused.
inline constexpr int kStoreFormatVersion = 6;
inline constexpr int kFirstPackedFormatVersion = 5;
inline constexpr int kOldestReadableFormatVersion = 2;

struct StoreMeta {
  int format_version = kStoreFormatVersion;
  Dims3 dims;
  DataType dtype = DataType::kU8;
  Vec3 spacing{1, 1, 1};
  Dims3 block{32, 32, 32};
  int levels = 0;
  Quantizer quantizer;
  double value_min = 0, value_max = 0;  // over the finite voxels of the volume, stored units
  // f32 voxels that are +-Inf or NaN: stored bit-exactly, but left out of every summary
  // (value range, node statistics, tables, errors), so that those stay finite.
  int64_t nonfinite_voxels = 0;
  // The file's scaling (NIfTI scl_slope, scl_inter): data value = slope * stored + inter.
  // Voxels are stored as in the file; transfer functions and shown value ranges are in
  // data units (transfer_function.h: in_stored_units). Identity for older stores.
  double scale_slope = 1, scale_inter = 0;
  // The input's placement in world space (NIfTI qform/sform, orientation.h): shown by info,
  // rendered by. Absent (codes 0) for other inputs and older stores.
  Orientation orientation;
  int64_t nodes = 0, empty_nodes = 0;
  int64_t raw_bytes = 0;     // dims.count() * dtype size
  int64_t stored_bytes = 0;  // coefficient (+ format 2: apron) values as stored (compressed)
  int64_t apron_bytes = 0;   // of which the apron (format 2; 0 from format 3 on)
  int64_t table_bytes = 0;   // histograms + correspondence tables as stored
  int64_t record_bytes = 0;  // node records as stored (format 5; older stores: 0, not recorded)
  int pack_shift = 6;        // format 5: the cube of blocks in a pack (pack.h: 6, 3 or 0)
  double threshold = 0;      // detail threshold; 0 = lossless
  int zstd_level = 0;
  std::string source;        // input file name
};

// Per-node record. Flags and layout are stored on disk: do not change, only append.
struct NodeRecord {
  enum Flags : uint32_t {
    kConstant = 1u << 0,  // all voxels equal `constant` (format 2: apron included): nothing stored
  };
  uint32_t flags = 0;
  double constant = 0;
  double mean = 0, min = 0, max = 0;  // over valid voxels, data units
  uint64_t valid_voxels = 0;
  // Data-space error of this node against its parent (parent interpolated at each of this
  // node's voxels): MSE, and SNRMSE = MSE / (variance of this node + 1). 0 for the root.
  double mse = 0, snrmse = 0;
  // Eqn 1 over the subtree (e(b) = sum_j e_bj + max_j e(b_j), leaves C = 0: a constant C
  // would shift every raw error alike and never change the refinement order), normalised so
  // the largest node is 1.
  double mse_error = 0, snrmse_error = 0;
  uint32_t coef_bytes = 0;   // stored size in "coef"
  uint32_t apron_bytes = 0;  // of which the apron
  // Value ranges for emptiness decisions (issue 14; docs/FORMAT.md "node record"), an
  // optional trailing extension of the record: written by imports from this build on
  // (has_ranges), absent from older stores (ErrorModel computes a bound at load instead).
  //   brick_min/max:   over the node's brick as the Reconstructor hands it out, apron
  //                    included (the values its ray caster samples)
  //   subtree_min/max: brick range of the node and of every descendant, united: the values
  //                    any brick of its subtree could sample (an inner node's own min/max,
  //                    of averaged voxels, do not bound its descendants)
  bool has_ranges = false;
  double brick_min = 0, brick_max = 0;
  double subtree_min = 0, subtree_max = 0;

  bool is_constant() const { return flags & kConstant; }
  std::string Encode() const;
  static Status Decode(const std::string& bytes, NodeRecord* out);
};

// Which data file a store is: a store re-imported at the same path (`import --force` renames
// a new directory into place) is another file, even when its header is the same.
struct StoreFileId {
  uint64_t dev = 0, ino = 0;
  int64_t size = 0, mtime_ns = 0;
  bool operator==(const StoreFileId&) const = default;
};

class Store {
 public:
  ~Store();
  Store(const Store&) = delete;
  Store& operator=(const Store&) = delete;

  // Opens an existing, complete store read-only. Errors: NotFound (no such store),
  // Corruption (bad magic, no header: an import that did not finish), Unsupported
  // (format version). A store whose lock file cannot be written (another user's store, a
  // read-only directory or file system) opens without LMDB's lock file (MDB_NOLOCK): a
  // store is written once, into PATH.partial, and never changes under its readers.
  static Result<std::unique_ptr<Store>> Open(const std::string& path);

  const std::string& path() const { return path_; }
  // What the store takes on disk, as `du -b` counts it: every regular file in the store's
  // directory but LMDB's lock file (a reader table, not data).
  int64_t file_bytes() const;
  // The data file this object reads, as it was when opened (fstat of LMDB's descriptor).
  const StoreFileId& file_id() const { return file_id_; }
  // The data file at `path` now: differs from file_id() once the store was replaced there.
  // Errors: NotFound (no store at path now), IoError.
  static Result<StoreFileId> CurrentFileId(const std::string& path);
  // XXH64 of the meta header and file_id(): what the daemon and its clients compare to
  // agree on the store's content, and what keys its blocks in the daemon's disk tier.
  uint64_t fingerprint() const;
  const StoreMeta& meta() const { return meta_; }
  const Layout& layout() const { return layout_; }
  // The XXH3-64 checksum that seals the stored meta header: what the store's summary file
  // names as the header it belongs to (storage/node_summary.h).
  uint64_t header_checksum() const { return header_checksum_; }

  Result<NodeRecord> node(NodeId n) const;
  // The coded coefficients of n (codec.h), checksum verified; empty for constant nodes, Corruption if missing else.
  Result<std::string> coefficients(NodeId n) const;
  // The same without a copy: calls fn with the bytes in the map. They are valid only
  // during fn. fn is not called for constant nodes (NotFound is returned).
  Status read_coefficients(NodeId n, const std::function<Status(std::string_view)>& fn) const;
  Result<Histogram> histogram(NodeId n) const;
  // The table between `child` and its parent. REQUIRES: child.level() > 0.
  Result<CorrTable> correspondence(NodeId child) const;
  // Every node record, in key order (levels from the root down).
  Status for_each_node(const std::function<Status(NodeId, const NodeRecord&)>& fn) const;
  // Drops this process's pages of the read-only map (madvise MADV_DONTNEED; the file keeps
  // the data, a later read maps it again): a pass over every node (ErrorModel::Open) would
  // otherwise leave the pages it touched in the RSS, up to the whole file. Views into the
  // map stay valid. Thread-safe.
  void drop_mapped_pages() const;

 private:
  Store() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
  std::string path_;
  StoreFileId file_id_;
  StoreMeta meta_;
  Layout layout_;
  uint64_t header_checksum_ = 0;
  friend class StoreWriter;
};

// Builds a new store. Values are buffered and committed in batches; the meta header is
// written in the last transaction, so a store whose writer did not Finish() never opens.
// The writer works in PATH.partial/ and renames it to PATH on Finish(). Replacing a store
// (overwrite) swaps the two directories in one rename (RENAME_EXCHANGE; where the file
// system lacks it, the old store is renamed aside first), syncs the parent directory and
// only then deletes the old store, so PATH is always one complete store or the other.
// Thread-safety: one thread.
class StoreWriter {
 public:
  ~StoreWriter();
  // Fails if PATH exists (unless overwrite) or can't be created. overwrite replaces only
  // a voltree store (is_voltree_store): anything else at PATH is refused, and so is a
  // PATH.partial that is not a leftover of an import.
  // format_version: kStoreFormatVersion (packs: the values are put into a scratch file
  // PATH.partial/build.mdb and packed into data.mdb by Finish) or an older one (2: the
  // per-node databases of data.mdb, written as they come).
  static Result<std::unique_ptr<StoreWriter>> Create(const std::string& path, bool overwrite,
                                                     int format_version = kStoreFormatVersion);

  Status put_node(NodeId n, const NodeRecord& r);
  // A record put before (committed or not). Errors: NotFound, Corruption.
  Result<NodeRecord> get_node(NodeId n);
  // Calls fn on every record put so far, in key order, and writes back what it leaves;
  // committed in batches, so it takes bounded memory whatever the node count.
  Status rewrite_nodes(const std::function<void(NodeId, NodeRecord*)>& fn);
  Status put_coefficients(NodeId n, const std::string& coded);
  Status put_histogram(NodeId n, const std::string& coded);
  Status put_correspondence(NodeId child, const std::string& coded);
  // Format 5: packs every node's values into data.mdb (its histogram left out where it is
  // its table's child marginal; meta's table and record bytes are what is stored then).
  // Writes the header, commits, syncs and renames PATH.partial -> PATH.
  Status Finish(const StoreMeta& meta);
  // The header Finish wrote (format 5: with the byte counts as packed).
  const StoreMeta& written_meta() const;

 private:
  StoreWriter() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// Whether PATH is a voltree store: a directory (not a symlink) whose meta record carries
// the store magic (of any format version, readable by this build or not).
bool is_voltree_store(const std::string& path);

std::string store_meta_to_json(const StoreMeta& m);
Status store_meta_from_json(const std::string& json, StoreMeta* out);

}  // namespace voltree
