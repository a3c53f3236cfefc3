// Image-space quality (docs/PAPER.md §8): per-pixel CIELUV colour difference ΔE between two
// images (storage/colour.h: sRGB D65 -> L*u*v*), its statistics, and a colour-mapped
// picture of it. ΔE >= 6 is the paper's "noticeable distortion".
#pragma once

#include <vector>

#include "render/image.h"
#include "storage/status.h"

namespace voltree::render {

inline constexpr double kNoticeableDeltaE = 6.0;

struct DeltaEStats {
  int width = 0, height = 0;
  double mean = 0, max = 0;
  double pct_ge_6 = 0;      // % of pixels with ΔE >= 6
  int64_t count_ge_6 = 0;
  std::vector<float> per_pixel;  // width * height, top row first
};

// Errors: InvalidArgument when the sizes differ.
Result<DeltaEStats> delta_e(const Image& a, const Image& b);

// ΔE as colours: black (0) through blue and magenta to red at the noticeable threshold (6)
// and on to yellow and white at 3x it; values past 18 saturate.
Image delta_e_image(const DeltaEStats& stats);

}  // namespace voltree::render
