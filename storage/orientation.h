// A volume's placement in world space, as NIfTI records it: the qform and the sform, each a
// voxel (i, j, k) -> world (x, y, z) mm affine with its method code. Kept in the store's
// meta (FORMAT.md `orientation`), shown by `voltree info`, and the renderer orbits the
// volume in world space by it (render/camera.h OrbitInWorld).
#pragma once

#include <array>
#include <string>

namespace voltree {

struct Orientation {
  // NIfTI codes: 0 absent, 1 scanner, 2 aligned, 3 Talairach, 4 MNI-152 (5 template).
  int qform_code = 0, sform_code = 0;
  // Row-major 4x4: world = m * (i, j, k, 1); the last row (0, 0, 0, 1).
  std::array<double, 16> qform{}, sform{};

  bool present() const { return qform_code > 0 || sform_code > 0; }
  // The transform a NIfTI viewer places the volume by: the sform when given, else the qform.
  bool uses_sform() const { return sform_code > 0; }
  const std::array<double, 16>& voxel_to_world() const { return uses_sform() ? sform : qform; }
  int code() const { return uses_sform() ? sform_code : qform_code; }
};

// "scanner", "aligned", "talairach", "mni", "template", else "code N".
std::string orientation_code_name(int code);

}  // namespace voltree
