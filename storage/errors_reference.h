// The voxel-by-voxel reference of storage/errors.h: the same multiresolution errors
// computed without summary tables. For every parent-child pair it reconstructs both
// nodes from the store, interpolates the parent at each valid child voxel with
// interpolate_parent (the helper the import builds its tables with), quantises both values
// with the store's quantiser, evaluates the transfer function and the CIELUV conversion
// per voxel (Eqn 9), sums Eqns 7-8 voxel by voxel, and aggregates Eqn 1 recursively.
//
// It also recomputes the data-space MSE and SNRMSE of every pair from the voxels.
// Used by the tests (table-based == reference) and by bench/errors (how much faster the
// tables are). Slow by design: O(voxels) per transfer function.
#pragma once

#include <cstdint>
#include <vector>

#include "storage/errors.h"
#include "storage/store.h"
#include "storage/transfer_function.h"

namespace voltree {

struct ReferenceNode {
  NodeId id;
  double pair_error = 0;       // e_ij against the parent (the chosen metric); root 0
  double raw_error = 0;        // Eqn 1
  double error = 0;            // normalised
  double emission = 0;         // |CIELUV(c(m)α(m))|
  double covariance = 0, luminance = 1, contrast = 1;  // image metric factors
  double mse = 0, snrmse = 0;  // data space, recomputed from the voxels
  double mean = 0;             // recomputed from the voxels
};

struct ReferenceErrors {
  std::vector<ReferenceNode> nodes;  // sorted by id (the store's key order)
  double normaliser = 1;
  uint64_t voxels = 0;               // child voxels visited
  int64_t pairs = 0;
  double reconstruct_seconds = 0;    // decoding nodes + interpolating parents (TF-free)
  double voxel_seconds = 0;          // the per-voxel TF, colour and sums (per TF change)
  const ReferenceNode* find(NodeId id) const;
};

// Errors: what the store or the reconstruction reports.
Result<ReferenceErrors> reference_errors(const Store& store, const TransferFunction& tf,
                                         ErrorMetric metric, const ErrorOptions& options = {});

}  // namespace voltree
