// Quantisation of data values to 256 levels, for the summary tables only (the voxels
// themselves stay lossless). u8 data maps to itself; other types map uniformly over
// [lo, hi] or by the global histogram (equal-population bins).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "storage/types.h"

namespace voltree {

class Quantizer {
 public:
  // Stored on disk (store meta): do not change.
  enum class Mode : uint8_t { kIdentity = 0, kUniform = 1, kHistogram = 2 };

  Quantizer() = default;
  static Quantizer Identity();                       // u8
  static Quantizer Uniform(double lo, double hi);
  // edges: 255 increasing thresholds; level k holds values in [edges[k-1], edges[k]).
  // centers: 256 representative values (mean data value of each level).
  static Quantizer Histogram(std::vector<double> edges, std::vector<double> centers);

  Mode mode() const { return mode_; }
  double lo() const { return lo_; }
  double hi() const { return hi_; }
  const std::vector<double>& edges() const { return edges_; }
  const std::vector<double>& centers() const { return centers_; }

  // Data value -> level 0..255.
  uint8_t quantize(double v) const;
  // Level -> the data value it stands for (where the transfer function is sampled).
  double level_value(int level) const;
  // Data-space width covered by the 256 levels (lo..hi), e.g. for sampling a TF finer.
  static const char* mode_name(Mode m);

 private:
  Mode mode_ = Mode::kIdentity;
  double lo_ = 0, hi_ = 255;
  std::vector<double> edges_, centers_;
};

}  // namespace voltree
