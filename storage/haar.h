// Integer Haar lifting (the S-transform), one level, separable in x, then y, then z.
//
// For a pair (a, b):   h = a - b,   l = b + floor(h / 2)  (= floor((a + b) / 2))
// and back:            b = l - floor(h / 2),   a = h + b.
// Integer in, integer out, exactly invertible. After the forward transform of a block of
// bx*by*bz values (all even), the octant [0, b/2)^3 holds the low-pass (what the parent
// takes) and the other seven octants the detail coefficients.
#pragma once

#include <cstdint>

#include "storage/types.h"

namespace voltree {

// In place on `v` (x fastest, dims b). REQUIRES: b even on every axis.
// `tmp` has room for b.count() values (scratch).
template <typename W>
void haar_forward(W* v, const Dims3& b, W* tmp);
template <typename W>
void haar_inverse(W* v, const Dims3& b, W* tmp);

// The z and y steps of haar_inverse (the x step is left to the caller). `tmp` as above.
template <typename W>
void haar_inverse_zy(W* v, const Dims3& b, W* tmp);

// One inverse lifting step on n pairs held in separate arrays (whole rows or planes):
// low-pass l and detail h give back the pair's first value a and second value b. The four
// arrays must not overlap, so that the loop vectorises.
template <typename W>
inline void haar_inverse_step(const W* __restrict l, const W* __restrict h, int64_t n,
                              W* __restrict a, W* __restrict b) {
  for (int64_t k = 0; k < n; ++k) {
    const W bb = l[k] - (h[k] >> 1);
    b[k] = bb;
    a[k] = h[k] + bb;
  }
}

// The low-pass of one 2x2x2 cell, exactly as haar_forward computes it (x pairs, then y,
// then z): what a parent voxel holds.
template <typename W>
inline W haar_lowpass_cell(W v000, W v100, W v010, W v110, W v001, W v101, W v011, W v111) {
  auto l = [](W a, W b) -> W { return b + ((a - b) >> 1); };
  return l(l(l(v000, v100), l(v010, v110)), l(l(v001, v101), l(v011, v111)));
}

}  // namespace voltree
