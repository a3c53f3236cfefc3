// The decoded summary tables of a store (issue 21): every node's correspondence table, that
// table's parent marginal and the node's histogram in the compact form the image errors sum
// (4-byte cells), in the store's optional file "tables" (next to data.mdb and "summary"). A
// viewer's error model maps it read-only (ErrorModel::Open) instead of decoding each table
// from the store into its own cache: the image metric's first pass reads no table from
// LMDB, and every viewer of the store shares the same page-cache pages instead of holding
// its own decoded copy (2.3 GiB at 2.4 M nodes).
//
// Derived data, written only on request (`voltree summarize --tables`): a store without
// the file, or with one that does not match its header, is read as before. A chunk that
// fails its checksum when first used is not used; its nodes are read from the store.
//
//   file "tables" (little-endian):
//     header, 128 bytes: magic "voltree-tables\0\0" (16), version u32 (1), nodes per chunk
//       u32 (4096), node count u64, the store header's checksum u64 (as "summary"), file
//       bytes u64, XXH3-64 of the chunk directory u64; the bounds section: offset u64 (0:
//       none), floats u64, metric u32 (ErrorMetric), floats a node u32, XXH3-64 u64;
//       reserved (32); XXH3-64 of the 120 bytes before it u64
//     chunk directory: ⌈nodes / 4096⌉ entries, per chunk {offset u64, bytes u64, cells u32, marginal bins u32,
//       histogram bins u32, reserved u32, XXH3-64 of the chunk's bytes u64} (40 bytes)
//     chunks, each at an offset that is a multiple of 8, for nodes [c·4096, c·4096 + k):
//       valid voxels u64 × k; cell, marginal and histogram starts u32 × (k + 1) each;
//       cells (TableCell) × cells; marginal bins (TableBin); histogram bins (TableBin)
//     the bounds section, where there is one: LazyErrors' X of one image metric (floats a
//       node × node count, f32), TF-independent: a viewer of that metric skips the pass
//       over every table that builds it
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "storage/status.h"

namespace voltree {

inline constexpr char kTablesFileName[] = "tables";
inline constexpr uint32_t kTablesVersion = 1;
inline constexpr uint32_t kTablesChunkNodes = 4096;

// One non-zero cell of a correspondence table (or a part of its count: counts past 65535,
// blocks larger than 32³, are held as several cells), and one non-empty bin of a sparse
// histogram: ErrorModel's compact tables, in memory and in the file alike.
struct TableCell {
  uint8_t parent, child;
  uint16_t count;
};
struct TableBin {
  uint16_t level;
  uint16_t count;
};
static_assert(sizeof(TableCell) == 4 && sizeof(TableBin) == 4, "the tables file's cells");

// One node's tables as the file holds them (pointers into the map, or into the writer's input).
struct NodeTablesRef {
  uint64_t valid_voxels = 0;
  const TableCell *cells = nullptr, *cells_end = nullptr;
  const TableBin *marginal = nullptr, *marginal_end = nullptr;
  const TableBin *hist = nullptr, *hist_end = nullptr;
};

// An entry of the chunk directory (the file's layout).
struct TablesChunkEntry {
  uint64_t offset, bytes;
  uint32_t cells, marginal, hist, reserved;
  uint64_t checksum;
};
static_assert(sizeof(TablesChunkEntry) == 40, "the tables file's chunk directory");

// Writes DIR/tables through DIR/tables.partial (synced, renamed, the directory synced): the
// file is there whole or not at all. Chunks are added in order, each of kTablesChunkNodes
// nodes (the last one the rest).
class TablesFileWriter {
 public:
  ~TablesFileWriter();  // an unfinished file is removed
  TablesFileWriter(const TablesFileWriter&) = delete;
  TablesFileWriter& operator=(const TablesFileWriter&) = delete;
  static Result<std::unique_ptr<TablesFileWriter>> Create(const std::string& dir, uint64_t header_checksum,
                                                          int64_t node_count);
  // The next chunk's nodes, in key order. InvalidArgument for a chunk of the wrong size or
  // past 2^32 cells.
  Status add_chunk(const std::vector<NodeTablesRef>& nodes);
  // After the last chunk (at most once): `per_node` floats a node of metric `metric` (the
  // value of the ErrorMetric), node count × per_node of them.
  Status add_bounds(uint32_t metric, uint32_t per_node, const std::vector<float>& bounds);
  Status finish();
  int64_t bytes_written() const { return offset_; }

 private:
  TablesFileWriter() = default;
  std::string path_, partial_;
  int fd_ = -1;
  uint64_t header_checksum_ = 0;
  int64_t nodes_ = 0, added_ = 0, offset_ = 0;
  std::vector<TablesChunkEntry> dir_;
  std::vector<char> buffer_;
  uint64_t bounds_offset_ = 0, bounds_count_ = 0, bounds_checksum_ = 0;
  uint32_t bounds_metric_ = 0, bounds_width_ = 0;
  bool done_ = false;
};

// A store's tables file mapped read-only. Open reads and checks the header and the chunk
// directory (against the store's header checksum and node count); a chunk is checked
// against its checksum, and its starts against its counts, the first time one of its nodes
// is asked for (so a viewer that never sums a table pages in none). Thread-safe.
// NotFound: the store has none; Corruption or Unsupported: it is not this store's, or not
// this version.
class TablesMap {
 public:
  ~TablesMap();
  TablesMap(const TablesMap&) = delete;
  TablesMap& operator=(const TablesMap&) = delete;
  static Result<std::unique_ptr<TablesMap>> Open(const std::string& store_dir, uint64_t header_checksum,
                                                 int64_t node_count);
  // Node i's tables; false when its chunk failed its check (*why says which, once per chunk:
  // empty when the chunk was checked before).
  bool node(int64_t i, NodeTablesRef* out, std::string* why = nullptr) const;
  // The bounds section of `metric` with `per_node` floats a node, checked against its
  // checksum on first use; null when the file has none of that metric or it failed (*why
  // says why, once).
  const float* bounds(uint32_t metric, uint32_t per_node, std::string* why = nullptr) const;
  // Every chunk checked now (voltree verify); the first failure.
  Status check_all() const;
  int64_t file_bytes() const { return static_cast<int64_t>(map_bytes_); }
  int64_t size() const { return count_; }
  const std::string& path() const { return path_; }

 private:
  TablesMap() = default;
  Status check_chunk(size_t c) const;
  std::string path_;
  void* map_ = nullptr;
  size_t map_bytes_ = 0;
  int64_t count_ = 0;
  std::vector<TablesChunkEntry> chunks_;
  uint64_t bounds_offset_ = 0, bounds_count_ = 0, bounds_checksum_ = 0;
  uint32_t bounds_metric_ = 0, bounds_width_ = 0;
  mutable std::atomic<uint8_t> bounds_state_{0};  // 0 not checked yet, 1 good, 2 failed
  // Per chunk: 0 not checked yet, 1 good, 2 failed.
  std::unique_ptr<std::atomic<uint8_t>[]> state_;
};

}  // namespace voltree
