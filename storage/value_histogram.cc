#include "storage/value_histogram.h"

#include <algorithm>
#include <string>

namespace voltree {

int histogram_level(const Layout& layout, int64_t max_nodes) {
  int level = 0;
  for (int l = 0; l < layout.levels(); ++l) {
    if (layout.grid(l).count() <= max_nodes) level = l;
  }
  return level;
}

Result<ValueHistogram> value_histogram(const Store& store, int bins, int level) {
  const Layout& layout = store.layout();
  if (level < 0) level = histogram_level(layout, 4096);
  if (level >= layout.levels())
    return Status::InvalidArgument("level " + std::to_string(level) + " out of range: the store has levels 0.." +
                                   std::to_string(layout.levels() - 1));
  if (bins < 1) return Status::InvalidArgument("bins must be at least 1");

  const StoreMeta& meta = store.meta();
  auto to_data = [&](double stored) { return meta.scale_slope * stored + meta.scale_inter; };
  ValueHistogram h;
  h.level = level;
  h.value_min = std::min(to_data(meta.value_min), to_data(meta.value_max));
  h.value_max = std::max(to_data(meta.value_min), to_data(meta.value_max));
  h.lo = h.value_min;
  h.hi = h.value_max;
  if (!(h.hi > h.lo)) h.lo -= 0.5, h.hi += 0.5;
  h.level_values.resize(256);
  h.level_counts.assign(256, 0);
  for (int k = 0; k < 256; ++k) h.level_values[k] = to_data(meta.quantizer.level_value(k));

  const Dims3 grid = layout.grid(level);
  for (int64_t z = 0; z < grid.z; ++z) {
    for (int64_t y = 0; y < grid.y; ++y) {
      for (int64_t x = 0; x < grid.x; ++x) {
        const NodeId n = NodeId::Make(level, x, y, z);
        ASSIGN_OR_RETURN(Histogram nh, store.histogram(n));
        for (int k = 0; k < 256; ++k) h.level_counts[k] += nh.count[k];
        ++h.nodes;
      }
    }
  }
  h.bins.assign(bins, 0.0);
  for (int k = 0; k < 256; ++k) {
    // Halves: (v − lo) / (hi − lo) without overflowing for values near ±DBL_MAX.
    const double t = (h.level_values[k] / 2 - h.lo / 2) / (h.hi / 2 - h.lo / 2);
    const int b = std::clamp(static_cast<int>(t * bins), 0, bins - 1);
    h.bins[b] += static_cast<double>(h.level_counts[k]);
    h.total += h.level_counts[k];
  }
  return h;
}

}  // namespace voltree
