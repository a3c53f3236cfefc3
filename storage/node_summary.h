// The per-node summary of a store (issue 21): what a viewer's error model needs of every
// node it may reach, computed once from the node records, TF-independent, in a fixed-width
// layout sorted by node id, in the store's file "summary" (next to data.mdb). A viewer maps
// it read-only (ErrorModel::Open): its resident memory is the pages the cut touches, not
// the node count, and opening reads no node record.
//
//   file "summary" (little-endian):
//     header, 64 bytes: magic "voltree-summary\0" (16), version u32 (2), entry bytes u32
//       (56), node count u64, the store header's checksum u64 (the XXH3-64 that seals the
//       meta "header" value: the summary belongs to that header), flags u32 (bit 0: every
//       record had the subtree ranges), entries per chunk u32 (4096), reserved u64,
//       XXH3-64 of the 56 bytes before it u64
//     chunk checksums: one XXH3-64 u64 per chunk of 4096 entries (the last one shorter)
//     entries: SummaryEntry, one per node in key order (= the dense index of ErrorModel)
//
// Written by StoreWriter::Finish before the header (an import that did not finish leaves no
// store at all), or added to an older store by `voltree summarize` (written as
// summary.partial, synced, renamed: the file is there whole or not at all). Derived data: a
// store without it (or with one that does not match its header) is read by today's pass
// over the node records.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "storage/layout.h"
#include "storage/node_id.h"
#include "storage/quantizer.h"
#include "storage/status.h"
#include "storage/store.h"

namespace voltree {

inline constexpr char kSummaryFileName[] = "summary";
// Version 2 added the pair errors (mse, snrmse); a version-1 file is not used (the record
// pass instead, or `voltree summarize` rewrites it).
inline constexpr uint32_t kSummaryVersion = 2;
inline constexpr uint32_t kSummaryChunkEntries = 4096;

// One node: 56 bytes, the file's layout (little-endian hosts only: checked at build).
struct SummaryEntry {
  uint64_t id = 0;                 // NodeId raw
  // The values any brick of the node's subtree could sample (ErrorModel::subtree_min/max):
  // the exact ranges of the records, or the bound computed for older records.
  double subtree_lo = 0, subtree_hi = 0;
  // The record's data-space pair errors (the node with its parent, as the import stored
  // them): the errors of mse and snrmse, so that their selection reads no record.
  double mse = 0, snrmse = 0;
  // LazyErrors' X for mse and snrmse: Eqn 1 of the stored pair errors over the subtree
  // (leaves 0), times the bound margin, rounded up to a float.
  float x_mse = 0, x_snrmse = 0;
  int32_t parent = -1;             // dense index of the parent, -1 for the root
  uint8_t mean_level = 0;          // the quantised mean of the record
  // The quantised subtree range (0..255 when the range is empty or not finite) and the
  // largest |q(m_parent) − q(m_child)| over the subtree's pairs (LazyErrors' bounds).
  uint8_t range_lo = 0, range_hi = 255;
  uint8_t mean_gap = 0;
};
static_assert(sizeof(SummaryEntry) == 56, "the summary's on-disk entry");

// LazyErrors' bounds carry this relative margin against rounding, and are stored rounded up.
inline constexpr double kBoundMargin = 1.0 + 1e-6;
float round_up_to_float(double x);

// Builds the summary from the node records, in key order (the import's Finish, the record
// pass of ErrorModel::Open and Load, `voltree summarize`: one code path, so the entries
// are the same whichever wrote them).
class SummaryBuilder {
 public:
  SummaryBuilder(const Layout& layout, const Quantizer& quantizer);
  // REQUIRES: ids in increasing key order (Internal otherwise).
  Status add(NodeId id, const NodeRecord& record);
  // Links parents (Corruption when a node lies outside the layout, lacks its parent, or the
  // count differs from the layout's), bounds the ranges where a record lacks them, then
  // the mean gaps and X bottom-up. The entries are then taken.
  Status finish();
  bool exact_ranges() const { return exact_ranges_; }
  int64_t size() const { return static_cast<int64_t>(entries_.size()); }
  std::vector<SummaryEntry> take() { return std::move(entries_); }
  // The transient bytes a builder of n nodes holds (the import's Finish reports it).
  static int64_t bytes_for(int64_t n);

 private:
  int64_t index_of(uint64_t raw) const;
  const Layout& layout_;
  Quantizer quantizer_;
  std::vector<SummaryEntry> entries_;
  std::vector<double> node_min_, node_max_, mse_, snrmse_;
  bool exact_ranges_ = true;
};

// The summary of every record of `store` (a pass over the node records).
struct BuiltSummary {
  std::vector<SummaryEntry> entries;
  bool exact_ranges = false;
};
Result<BuiltSummary> BuildSummary(const Store& store);

// Writes DIR/summary (through DIR/summary.partial, synced, renamed, the directory synced).
Status WriteSummaryFile(const std::string& dir, uint64_t header_checksum, bool exact_ranges,
                        const std::vector<SummaryEntry>& entries);

// A store's summary file mapped read-only. Open checks the header against the store (its
// header checksum and node count) and every chunk's checksum (read with pread, so the check
// leaves no page of the map resident). NotFound: the store has none; Corruption: it does
// not match or a checksum fails.
class SummaryMap {
 public:
  ~SummaryMap();
  SummaryMap(const SummaryMap&) = delete;
  SummaryMap& operator=(const SummaryMap&) = delete;
  static Result<std::unique_ptr<SummaryMap>> Open(const std::string& store_dir, uint64_t header_checksum,
                                                  int64_t node_count);
  const SummaryEntry* entries() const { return entries_; }
  int64_t size() const { return count_; }
  bool exact_ranges() const { return exact_ranges_; }
  int64_t file_bytes() const { return static_cast<int64_t>(map_bytes_); }

 private:
  SummaryMap() = default;
  void* map_ = nullptr;
  size_t map_bytes_ = 0;
  const SummaryEntry* entries_ = nullptr;
  int64_t count_ = 0;
  bool exact_ranges_ = false;
};

}  // namespace voltree
