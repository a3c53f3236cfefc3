// A node's voxels <-> its "coef" value (codec.h for the byte format). Internal to
// storage/: the import encodes, the Reconstructor decodes.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>

#include "storage/layout.h"
#include "storage/status.h"
#include "storage/types.h"

namespace voltree {

struct EncodedNode {
  std::string coef;        // empty when constant
  bool constant = false;
  double constant_value = 0;
  uint32_t apron_bytes = 0;  // 0 in formats 3 and 4, which store no apron
};

// REQUIRES: voxels is the node's canonical block in the apron layout (layout.h), `dtype`
// values; the apron is read only with store_apron. threshold: details with |d| <= threshold
// become 0 (0 = lossless). store_apron: format 2 (the apron stored after the details;
// constant means the apron too), else format 4 (constant: every interior voxel equal).
Status encode_node(const Layout& layout, NodeId n, DataType dtype, const void* voxels,
                   double threshold, int zstd_level, bool store_apron, EncodedNode* out);

// Rebuilds the node's interior into `out` (apron layout) from the coefficients and the
// parent's interior (in the apron layout; its apron is not read; nullptr for the root).
// Format-2 coefficients also carry the apron, which is written too; formats 3-4 leave the
// apron for the caller (the Reconstructor assembles it from the neighbours).
// narrow: the node is i16, lossless, and its values span at most kNarrowSpan; then the
// inverse lifts in 16-bit lanes (twice the SIMD width), with the same result.
inline constexpr double kNarrowSpan = 8191;
Status decode_node(const Layout& layout, NodeId n, DataType dtype, std::string_view coef,
                   const void* parent_voxels, bool narrow, void* out);

// Fills every voxel of `out` (with apron) with v.
void fill_constant(const Layout& layout, DataType dtype, double v, void* out);

}  // namespace voltree
