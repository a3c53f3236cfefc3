// Camera: a perspective camera orbiting the centre of the volume, in physical units
// (leaf-voxel coordinates times the voxel spacing, so anisotropic scans keep their shape).
//
// --view AZ,EL,ZOOM: the eye sits on a sphere around the volume's centre at azimuth AZ
// (degrees, about the volume's z axis; 0 looks from -y towards +y, 90 from +x) and
// elevation EL (degrees above the xy plane), looking at the centre with z up. At ZOOM 1 the
// volume's bounding sphere just fits the vertical field of view; ZOOM 2 halves the distance.
// A store with a NIfTI orientation is orbited in world space instead (OrbitInWorld): the
// same angles about the world axes (RAS+).
#pragma once

#include <array>
#include <string>
#include <string_view>

#include "storage/status.h"
#include "storage/types.h"

namespace voltree::render {

// Column-major 4x4 matrix, as GL takes it.
struct Mat4 {
  std::array<double, 16> m{};  // m[col * 4 + row]
  static Mat4 Identity();
  double& at(int row, int col) { return m[col * 4 + row]; }
  double at(int row, int col) const { return m[col * 4 + row]; }
  Mat4 operator*(const Mat4& o) const;
  std::array<double, 4> operator*(const std::array<double, 4>& v) const;
  // REQUIRES: invertible.
  Mat4 inverse() const;
  std::array<float, 16> to_float() const;
};

struct View {
  double azimuth_deg = 30;
  double elevation_deg = 15;
  double zoom = 1;
  // Pan (`voltree view`'s right drag): the target moved off the volume's centre along the
  // image's right and up axes, in bounding-sphere radii. Not part of the --view text.
  double pan_x = 0, pan_y = 0;
  bool operator==(const View&) const = default;  // every field the same
  std::string ToString() const;  // "30,15,1"
};

// "AZ,EL,ZOOM" (ZOOM optional, > 0). InvalidArgument otherwise.
Result<View> parse_view(std::string_view s);

class Camera {
 public:
  static constexpr double kFovYDeg = 30;

  // volume_extent: the volume's size in physical units (dims * spacing); the volume spans
  // [0, extent]. REQUIRES: width, height > 0, extent positive.
  static Camera Orbit(const View& view, const Vec3& volume_extent, int width, int height);
  // The same orbit in world space (a NIfTI orientation, orientation.h): `local_to_world`
  // takes the physical frame above to world mm. The eye orbits the volume's world centre
  // with world +z up and azimuth 0 looking from world -y towards +y (RAS+: from behind,
  // superior up; 90 from the right), so a flipped or turned volume is seen as a NIfTI viewer
  // shows it. The camera returned works in the physical frame (its view matrix is the
  // world one times local_to_world): every consumer is unchanged.
  // REQUIRES: local_to_world rigid (a rotation, possibly with a flip, and a shift).
  static Camera OrbitInWorld(const View& view, const Vec3& volume_extent, const Mat4& local_to_world,
                             int width, int height);
  // Whether local_to_world flips (negative determinant): the faces then wind the other way
  // on screen.
  bool mirrored() const { return mirrored_; }

  const Vec3& eye() const { return eye_; }
  const Vec3& target() const { return target_; }
  // Unit vector from the eye towards the target.
  const Vec3& forward() const { return forward_; }
  double near_plane() const { return near_; }
  double far_plane() const { return far_; }
  int width() const { return width_; }
  int height() const { return height_; }
  const Mat4& view_matrix() const { return view_; }
  const Mat4& projection() const { return proj_; }
  // projection * view, and its inverse (clip -> physical).
  const Mat4& view_projection() const { return view_proj_; }
  const Mat4& inverse_view_projection() const { return inv_view_proj_; }

  // Pixel coordinates (x right, y down from the top row, in pixels) and view depth of a
  // physical point; depth <= 0 means behind the eye.
  struct Projected { double x, y, depth; };
  Projected project(const Vec3& p) const;
  // The screen rectangle [x0, x1) x [y0, y1) (pixels, clamped to the image) covered by a
  // physical box, and whether any of it is in front of the near plane and on screen.
  struct Rect { int x0 = 0, y0 = 0, x1 = 0, y1 = 0; bool empty() const { return x1 <= x0 || y1 <= y0; } };
  Rect screen_rect(const Vec3& lo, const Vec3& hi) const;

 private:
  Vec3 eye_, target_, forward_;
  bool mirrored_ = false;
  double near_ = 0, far_ = 0;
  int width_ = 0, height_ = 0;
  Mat4 view_, proj_, view_proj_, inv_view_proj_;
};

}  // namespace voltree::render
