#include "storage/quantizer.h"

#include <algorithm>
#include <cmath>

namespace voltree {

Quantizer Quantizer::Identity() { return Quantizer(); }

Quantizer Quantizer::Uniform(double lo, double hi) {
  Quantizer q;
  q.mode_ = Mode::kUniform;
  q.lo_ = lo;
  q.hi_ = hi > lo ? hi : lo + 1;
  return q;
}

Quantizer Quantizer::Histogram(std::vector<double> edges, std::vector<double> centers) {
  Quantizer q;
  q.mode_ = Mode::kHistogram;
  q.edges_ = std::move(edges);
  q.centers_ = std::move(centers);
  q.lo_ = q.centers_.empty() ? 0 : q.centers_.front();
  q.hi_ = q.centers_.empty() ? 255 : q.centers_.back();
  return q;
}

uint8_t Quantizer::quantize(double v) const {
  // NaN (an f32 voxel, or a parent interpolated from one) would make every cast below
  // undefined; +-Inf clamp to the end levels.
  if (std::isnan(v)) return 0;
  switch (mode_) {
    case Mode::kIdentity: {
      double r = std::nearbyint(v);
      return static_cast<uint8_t>(std::clamp(r, 0.0, 255.0));
    }
    case Mode::kUniform: {
      double t = (v - lo_) / (hi_ - lo_) * 256.0;
      return static_cast<uint8_t>(std::clamp(std::floor(t), 0.0, 255.0));
    }
    case Mode::kHistogram: {
      // Level k holds [edges[k-1], edges[k]).
      auto it = std::upper_bound(edges_.begin(), edges_.end(), v);
      return static_cast<uint8_t>(std::min<ptrdiff_t>(it - edges_.begin(), 255));
    }
  }
  return 0;
}

double Quantizer::level_value(int level) const {
  switch (mode_) {
    case Mode::kIdentity: return level;
    case Mode::kUniform: return lo_ + (level + 0.5) * (hi_ - lo_) / 256.0;
    case Mode::kHistogram:
      return level < static_cast<int>(centers_.size()) ? centers_[level] : hi_;
  }
  return level;
}

const char* Quantizer::mode_name(Mode m) {
  switch (m) {
    case Mode::kIdentity: return "identity";
    case Mode::kUniform: return "uniform";
    case Mode::kHistogram: return "histogram";
  }
  return "?";
}

}  // namespace voltree
