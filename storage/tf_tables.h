// TfTables: one transfer function sampled once, the single source of every TF lookup
// (issue 14): the renderer's 1D texture, the LOD's and the renderer's emptiness test, the
// visibility estimate's opacity and the errors' per-level colours all read this value, so
// that "transparent" and "what colour is level x" are decided by one rule everywhere.
//
// The rule is the GPU's: a data value v maps to the entry coordinate
//   u = clamp((v - lo) / (hi - lo), 0, 1) · (entries - 1)
// and the texture (GL_LINEAR, clamp to edge, texel centres at entries) interpolates
// between entries floor(u) and floor(u) + 1. Hence a value range [a, b] can reach entries
// floor(u(a)) .. ceil(u(b)), and it is transparent when all of those have opacity 0.
// sample(v) is that same linear interpolation on the CPU.
//
// The domain [lo, hi] is the TF's control-point span (widened by ±0.5 when it is a single
// value); values outside take the end entries (ParaView's clamping).
//
// An immutable value; cheap to share by const reference, thread-safe.
#pragma once

#include <vector>

#include "storage/status.h"
#include "storage/transfer_function.h"

namespace voltree {

class TfTables {
 public:
  static constexpr int kDefaultEntries = 4096;

  TfTables() = default;
  // Samples `tf` over its control-point span. REQUIRES: entries >= 2.
  static TfTables Build(const TransferFunction& tf, int entries = kDefaultEntries);
  // The same over [lo, hi]. REQUIRES: lo < hi, both finite, entries >= 2.
  static TfTables Build(const TransferFunction& tf, double lo, double hi, int entries = kDefaultEntries);

  double lo() const { return lo_; }
  double hi() const { return hi_; }
  int entries() const { return static_cast<int>(table_.size()); }
  // The straight colour and opacity per entry (entries() of them, over [lo, hi]).
  const std::vector<Rgba>& table() const { return table_; }
  // The renderer's texels: rgb as table(), a = optical depth -log2(1 - opacity) per
  // reference length (opacity 1 -> 24), so that interpolating it interpolates extinction.
  const std::vector<Rgba>& texels() const { return texels_; }

  // The entry coordinate of a data value, in [0, entries - 1].
  double coordinate(double value) const;
  // Colour and opacity at a value: linear between the two nearest entries (as the GPU).
  Rgba sample(double value) const;
  // Whether every value in [vmin, vmax] is drawn with opacity 0 (the one emptiness rule).
  // An empty range (vmin > vmax, e.g. NaN bounds) counts as not transparent.
  bool transparent(double vmin, double vmax) const;

 private:
  double lo_ = 0, hi_ = 1;
  double to_entry_ = 0;            // (entries - 1) / (hi - lo)
  std::vector<Rgba> table_, texels_;
  std::vector<int> prefix_;        // prefix counts of entries with opacity > 0
};

}  // namespace voltree
