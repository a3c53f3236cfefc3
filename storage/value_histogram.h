// The value histogram of a whole volume from its summary tables: the 256-level node
// histograms of one tree level summed, no voxel pass. `voltree hist` and the viewer's
// transfer-function editor show it.
#pragma once

#include <cstdint>
#include <vector>

#include "storage/status.h"
#include "storage/store.h"

namespace voltree {

struct ValueHistogram {
  int level = 0;           // the tree level the counts come from (leaf level: every voxel)
  int64_t nodes = 0;       // histograms read
  // The volume's value range, data units (scaling applied); min == max for a constant
  // volume.
  double value_min = 0, value_max = 1;
  // The bins' range: [value_min, value_max], or a unit window centred on a constant
  // volume's value (so that its one value sits in the middle bin, not at an edge).
  double lo = 0, hi = 1;
  // The 256 quantiser levels: the data value each stands for, and its count. Levels are
  // not evenly spaced (an equal-population quantiser), so show `bins`, not these.
  std::vector<double> level_values;
  std::vector<uint64_t> level_counts;
  // `bins` even bins over [lo, hi]: each level's count lands in the bin of its value.
  std::vector<double> bins;
  uint64_t total = 0;      // voxels counted (the valid voxels of that level)
  // The value a fraction t of the way from lo to hi (interpolated, not lo + (hi − lo)·t:
  // hi − lo overflows for values near ±DBL_MAX).
  double value_at(double t) const { return lo * (1 - t) + hi * t; }
  double bin_lo(int i) const { return value_at(i / static_cast<double>(bins.size())); }
};

// The deepest level whose node count is at most max_nodes (a level reads one histogram
// per node; every level holds the whole volume, coarser ones at lower resolution).
int histogram_level(const Layout& layout, int64_t max_nodes);

// Sums the histograms of every node of `level` (-1: histogram_level(layout, 4096)) into
// `bins` even bins. Errors: InvalidArgument (a level out of range, bins < 1), and the
// store's read errors (Corruption of a damaged table).
Result<ValueHistogram> value_histogram(const Store& store, int bins, int level = -1);

}  // namespace voltree
