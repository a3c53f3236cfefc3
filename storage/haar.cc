#include "storage/haar.h"

#include <cstring>

#include "storage/voxel.h"

namespace voltree {
namespace {

// x lines are contiguous pairs.
template <typename W>
inline void forward_x(W* p, int64_t n, W* tmp) {
  const int64_t h = n / 2;
  for (int64_t i = 0; i < h; ++i) {
    W a = p[2 * i], b = p[2 * i + 1];
    W d = a - b;
    tmp[i] = b + (d >> 1);
    tmp[h + i] = d;
  }
  std::memcpy(p, tmp, sizeof(W) * n);
}

template <typename W>
inline void inverse_x(W* p, int64_t n, W* tmp) {
  const int64_t h = n / 2;
  for (int64_t i = 0; i < h; ++i) {
    W l = p[i], d = p[h + i];
    W b = l - (d >> 1);
    tmp[2 * i] = d + b;
    tmp[2 * i + 1] = b;
  }
  std::memcpy(p, tmp, sizeof(W) * n);
}

// y and z: `n` contiguous rows of `len` values; pairs of whole rows, so the inner loop
// runs over contiguous memory and vectorises.
template <typename W>
inline void forward_rows(W* p, int64_t n, int64_t len, W* tmp) {
  const int64_t h = n / 2;
  for (int64_t i = 0; i < h; ++i) {
    const W* a = p + (2 * i) * len;
    const W* b = p + (2 * i + 1) * len;
    W* lo = tmp + i * len;
    W* hi = tmp + (h + i) * len;
    for (int64_t k = 0; k < len; ++k) {
      W d = a[k] - b[k];
      lo[k] = b[k] + (d >> 1);
      hi[k] = d;
    }
  }
  std::memcpy(p, tmp, sizeof(W) * n * len);
}

// As forward_rows, inverted, from p into dst (no copy back).
template <typename W>
inline void inverse_rows_to(const W* p, int64_t n, int64_t len, W* dst) {
  const int64_t h = n / 2;
  for (int64_t i = 0; i < h; ++i)
    haar_inverse_step(p + i * len, p + (h + i) * len, len, dst + (2 * i) * len,
                      dst + (2 * i + 1) * len);
}

}  // namespace

template <typename W>
void haar_inverse_zy(W* v, const Dims3& b, W* tmp) {
  const int64_t plane = b.x * b.y;
  inverse_rows_to(v, b.z, plane, tmp);
  for (int64_t z = 0; z < b.z; ++z) inverse_rows_to(tmp + z * plane, b.y, b.x, v + z * plane);
}
template void haar_inverse_zy<int16_t>(int16_t*, const Dims3&, int16_t*);
template void haar_inverse_zy<int32_t>(int32_t*, const Dims3&, int32_t*);
template void haar_inverse_zy<int64_t>(int64_t*, const Dims3&, int64_t*);
template void haar_inverse_zy<int128>(int128*, const Dims3&, int128*);

template <typename W>
void haar_forward(W* v, const Dims3& b, W* tmp) {
  const int64_t plane = b.x * b.y;
  for (int64_t r = 0; r < b.y * b.z; ++r) forward_x(v + r * b.x, b.x, tmp);
  for (int64_t z = 0; z < b.z; ++z) forward_rows(v + z * plane, b.y, b.x, tmp);
  forward_rows(v, b.z, plane, tmp);
}

template <typename W>
void haar_inverse(W* v, const Dims3& b, W* tmp) {
  haar_inverse_zy(v, b, tmp);
  for (int64_t r = 0; r < b.y * b.z; ++r) inverse_x(v + r * b.x, b.x, tmp);
}

template void haar_forward<int16_t>(int16_t*, const Dims3&, int16_t*);
template void haar_forward<int32_t>(int32_t*, const Dims3&, int32_t*);
template void haar_forward<int64_t>(int64_t*, const Dims3&, int64_t*);
template void haar_inverse<int16_t>(int16_t*, const Dims3&, int16_t*);
template void haar_inverse<int32_t>(int32_t*, const Dims3&, int32_t*);
template void haar_inverse<int64_t>(int64_t*, const Dims3&, int64_t*);
template void haar_forward<int128>(int128*, const Dims3&, int128*);
template void haar_inverse<int128>(int128*, const Dims3&, int128*);

}  // namespace voltree
