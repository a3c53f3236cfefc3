#include "storage/tf_tables.h"

#include <algorithm>
#include <cmath>

namespace voltree {

TfTables TfTables::Build(const TransferFunction& tf, int entries) {
  double lo = tf.domain_min(), hi = tf.domain_max();
  if (!(hi > lo)) {
    lo -= 0.5;
    hi += 0.5;
  }
  return Build(tf, lo, hi, entries);
}

TfTables TfTables::Build(const TransferFunction& tf, double lo, double hi, int entries) {
  TfTables t;
  entries = std::max(entries, 2);
  t.lo_ = lo;
  t.hi_ = hi > lo ? hi : lo + 1;
  t.to_entry_ = (entries - 1) / (t.hi_ - t.lo_);
  t.table_ = tf.table(entries, t.lo_, t.hi_);
  t.texels_ = t.table_;
  for (Rgba& x : t.texels_)
    x.a = x.a <= 0 ? 0.0f : (x.a >= 1 ? 24.0f : static_cast<float>(-std::log2(1.0 - x.a)));
  t.prefix_.assign(static_cast<size_t>(entries) + 1, 0);
  for (int i = 0; i < entries; ++i) t.prefix_[i + 1] = t.prefix_[i] + (t.table_[i].a > 0 ? 1 : 0);
  return t;
}

double TfTables::coordinate(double value) const {
  const double u = (value - lo_) * to_entry_;
  const double top = static_cast<double>(entries() - 1);
  if (!(u > 0)) return 0;  // NaN too
  return u < top ? u : top;
}

Rgba TfTables::sample(double value) const {
  if (table_.empty()) return {};
  const double u = coordinate(value);
  const int i0 = static_cast<int>(u);
  const int i1 = std::min(i0 + 1, entries() - 1);
  const float f = static_cast<float>(u - i0);
  const Rgba& a = table_[i0];
  const Rgba& b = table_[i1];
  return {a.r + f * (b.r - a.r), a.g + f * (b.g - a.g), a.b + f * (b.b - a.b), a.a + f * (b.a - a.a)};
}

bool TfTables::transparent(double vmin, double vmax) const {
  if (table_.empty()) return true;
  if (!(vmin <= vmax)) return false;
  const int i0 = static_cast<int>(std::floor(coordinate(vmin)));
  const int i1 = static_cast<int>(std::ceil(coordinate(vmax)));
  return prefix_[i1 + 1] - prefix_[i0] == 0;
}

}  // namespace voltree
