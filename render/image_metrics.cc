#include "render/image_metrics.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <string>

#include "storage/colour.h"

namespace voltree::render {

Result<DeltaEStats> delta_e(const Image& a, const Image& b) {
  if (a.width != b.width || a.height != b.height) {
    return Status::InvalidArgument("images differ in size: " + std::to_string(a.width) + "x" +
                                   std::to_string(a.height) + " and " + std::to_string(b.width) +
                                   "x" + std::to_string(b.height));
  }
  DeltaEStats s;
  s.width = a.width;
  s.height = a.height;
  const size_t n = static_cast<size_t>(a.width) * a.height;
  s.per_pixel.resize(n);
  double sum = 0;
  for (size_t i = 0; i < n; ++i) {
    const uint8_t* p = &a.rgb[3 * i];
    const uint8_t* q = &b.rgb[3 * i];
    double d = 0;
    if (p[0] != q[0] || p[1] != q[1] || p[2] != q[2]) {
      d = voltree::delta_e(srgb8_to_luv(p[0], p[1], p[2]), srgb8_to_luv(q[0], q[1], q[2]));
    }
    s.per_pixel[i] = static_cast<float>(d);
    sum += d;
    s.max = std::max(s.max, d);
    if (d >= kNoticeableDeltaE) ++s.count_ge_6;
  }
  if (n > 0) {
    s.mean = sum / static_cast<double>(n);
    s.pct_ge_6 = 100.0 * static_cast<double>(s.count_ge_6) / static_cast<double>(n);
  }
  return s;
}

Image delta_e_image(const DeltaEStats& stats) {
  // Control points (ΔE, r, g, b): dark below the threshold, hot at and above it.
  static constexpr std::array<std::array<double, 4>, 6> kRamp = {{
      {0, 0, 0, 0},
      {2, 0.05, 0.05, 0.45},
      {4, 0.45, 0.05, 0.65},
      {6, 0.95, 0.10, 0.10},
      {12, 1.00, 0.85, 0.10},
      {18, 1.00, 1.00, 1.00},
  }};
  Image img;
  img.width = stats.width;
  img.height = stats.height;
  img.rgb.resize(static_cast<size_t>(img.width) * img.height * 3);
  for (size_t i = 0; i < stats.per_pixel.size(); ++i) {
    const double d = std::clamp<double>(stats.per_pixel[i], 0, kRamp.back()[0]);
    size_t k = 1;
    while (k + 1 < kRamp.size() && d > kRamp[k][0]) ++k;
    const auto& lo = kRamp[k - 1];
    const auto& hi = kRamp[k];
    const double t = (d - lo[0]) / (hi[0] - lo[0]);
    for (int c = 0; c < 3; ++c) {
      const double v = lo[c + 1] + t * (hi[c + 1] - lo[c + 1]);
      img.rgb[3 * i + c] = static_cast<uint8_t>(std::lround(std::clamp(v, 0.0, 1.0) * 255));
    }
  }
  return img;
}

}  // namespace voltree::render
