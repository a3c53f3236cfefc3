// A hand-built NIfTI-1 header (offsets from nifti1.h), so that the tests of the readers, the
// import and the renderer's orientation do not depend on the library the reader uses.
#pragma once

#include <algorithm>
#include <cstdint>
#include <string>

namespace voltree::testing {

struct NiftiHeader {
  int ndim = 3;
  int dims[4] = {1, 1, 1, 1};  // x, y, z, t
  int16_t datatype = 4;        // int16
  int16_t bitpix = 16;
  float pixdim[4] = {1, 1, 1, 1};
  float vox_offset = 352;
  float slope = 0, inter = 0;  // scl_slope, scl_inter
  bool big_endian = false;
  const float* srow = nullptr;  // 12 values: an sform (code 2, aligned), none when null
};

// The header padded with zeros to vox_offset: append the voxels.
inline std::string nifti_header(const NiftiHeader& n) {
  std::string h(static_cast<size_t>(n.vox_offset), '\0');
  auto put = [&](size_t off, const void* v, size_t bytes) {
    std::string b(static_cast<const char*>(v), bytes);
    if (n.big_endian) std::reverse(b.begin(), b.end());
    h.replace(off, bytes, b);
  };
  const int32_t size = 348;
  put(0, &size, 4);
  const int16_t dim[8] = {static_cast<int16_t>(n.ndim),    static_cast<int16_t>(n.dims[0]),
                          static_cast<int16_t>(n.dims[1]), static_cast<int16_t>(n.dims[2]),
                          static_cast<int16_t>(n.dims[3]), 1, 1, 1};
  for (int i = 0; i < 8; ++i) put(40 + 2 * i, &dim[i], 2);
  put(70, &n.datatype, 2);
  put(72, &n.bitpix, 2);
  const float pd[8] = {1, n.pixdim[0], n.pixdim[1], n.pixdim[2], n.pixdim[3], 1, 1, 1};
  for (int i = 0; i < 8; ++i) put(76 + 4 * i, &pd[i], 4);
  put(108, &n.vox_offset, 4);
  put(112, &n.slope, 4);
  put(116, &n.inter, 4);
  h[123] = 2;  // xyzt_units: mm
  if (n.srow != nullptr) {
    const int16_t sform_code = 2;
    put(254, &sform_code, 2);
    for (int i = 0; i < 12; ++i) put(280 + 4 * i, &n.srow[i], 4);
  }
  h.replace(344, 4, std::string("n+1\0", 4));
  return h;
}

}  // namespace voltree::testing
