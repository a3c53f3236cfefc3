// The import in independent parts, for imports spread over many processes (voltree-mpi
// import, mpi/import_farm.h). The store they build is import_volume's bit for bit:
//
//   1. statistics: add_voxel_stats over every voxel, in any order and pieces, merged with
//      ImportStats::add (min, max, non-finite count and 16-bit histogram are order-free);
//   2. subtrees: the nodes under each node of a split level s, coded by code_subtree from
//      the leaf voxels of its region grown by a halo (Haar cells of aligned blocks need no
//      halo; the halo is the one-voxel apron of every level's blocks and of their parents,
//      2^(leaf - s) leaf voxels), with Eqn 1 over the subtree in its records;
//   3. the top: ImportAssembler puts every subtree's nodes into one store, codes levels
//      0 .. s from the split level's voxels (the subtrees' roots put together) exactly as
//      the import's second pass does, normalises Eqn 1 and finishes the store.
//
// Lossless only (threshold 0), format 5 (not --store-apron: format 2 writes values in the
// order they come).
#pragma once

#include <cmath>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "storage/import.h"
#include "storage/layout.h"
#include "storage/store.h"

namespace voltree {

struct ImportStats {
  double vmin = INFINITY, vmax = -INFINITY;  // the finite voxels'
  int64_t nonfinite = 0;
  std::vector<uint64_t> hist16;              // 65536 bins, or empty (not needed)
  void add(const ImportStats& other);
};

// Empty stats, with the 16-bit histogram where the quantiser needs it (u16, i16 under
// Quantizer::Mode::kHistogram).
ImportStats empty_import_stats(DataType t, Quantizer::Mode mode);
// Adds n voxels of type t (host order) as the import's first pass counts them.
void add_voxel_stats(DataType t, const void* voxels, size_t n, ImportStats* stats);

// One node as the import codes it (its record, coefficients, histogram, table).
struct CodedNode {
  NodeId id;
  NodeRecord rec;
  std::string coef, hist, corr;
};

// The subtrees' level: the shallowest level with at least `min_subtrees` nodes, and at most
// the level above the leaves (a subtree codes at least one level). REQUIRES: levels >= 2.
int import_split_level(const Layout& layout, int64_t min_subtrees);

// The leaf voxels a subtree under `root` is coded from: its region grown by the halo,
// clipped to the volume.
Box3 subtree_input_box(const Layout& layout, NodeId root);

// Codes every node under `root` (levels root.level() + 1 .. the leaves) from `leaf_voxels`
// (the volume's values over subtree_input_box, x fastest), with the quantiser the whole
// volume's stats give; records carry Eqn 1 over the subtree (not normalised) and the subtree
// ranges. emit gets each node, children before parents. *root_voxels: the root's voxels at
// its level over its valid tile (x fastest), what the top is coded from.
Status code_subtree(const Layout& layout, DataType t, NodeId root, const std::vector<char>& leaf_voxels,
                    const ImportStats& stats, const ImportOptions& options,
                    const std::function<Status(const CodedNode&)>& emit, std::vector<char>* root_voxels);

class ImportAssembler {
 public:
  // Starts the store at `out` (StoreWriter::Create: PATH.partial, options.overwrite).
  // `info`: the input's (dims, dtype, spacing, scaling); split: the subtrees' level.
  static Result<std::unique_ptr<ImportAssembler>> Create(const std::string& out, const VolumeInfo& info,
                                                         const ImportOptions& options, const ImportStats& stats,
                                                         int split);
  ~ImportAssembler();
  // A node of a subtree (code_subtree's), in any order.
  Status put(const CodedNode& node);
  // The split level's voxels (level_dims(split), x fastest): codes levels split .. 0, and
  // finishes the store (report as import_volume's).
  Status finish(const std::vector<char>& split_voxels, ImportReport* report);

 private:
  ImportAssembler() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace voltree
