// A NIfTI's orientation places the volume in world space when rendering (camera.h
// OrbitInWorld): the same voxels with an sform that flips x render as the mirror image of
// the store without one, seen from the mirrored azimuth; without the flip honoured they
// would render as the plain store does.
#include <gtest/gtest.h>

#include <cstdio>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "render/image.h"
#include "render_test_util.h"
#include "tests/nifti_test_file.h"

namespace voltree::render {
namespace {

using testing::run_voltree;

constexpr int kW = 96, kH = 96, kD = 48;

// A NIfTI-1 of the CT sample's box from (80, 80, 30), int16, 1 mm voxels; with an sform that
// takes voxel x to world -x when `flip_x` (LAS), none otherwise.
bool write_nifti(const std::string& path, bool flip_x) {
  std::FILE* f = std::fopen((std::string(VOLTREE_SOURCE_DIR) + "/data/samples/cranium.raw").c_str(), "rb");
  std::vector<int16_t> all(256 * 256 * 108);
  const bool whole = f && std::fread(all.data(), 2, all.size(), f) == all.size();
  if (f) std::fclose(f);
  if (!whole) return false;
  voltree::testing::NiftiHeader n;
  n.dims[0] = kW, n.dims[1] = kH, n.dims[2] = kD;
  const float srow[12] = {-1, 0, 0, 40, 0, 1, 0, -20, 0, 0, 1, 5};
  if (flip_x) n.srow = srow;
  std::string h = voltree::testing::nifti_header(n);
  for (int z = 0; z < kD; ++z)
    for (int y = 0; y < kH; ++y)
      h.append(reinterpret_cast<const char*>(&all[(static_cast<size_t>(30 + z) * 256 + 80 + y) * 256 + 80]), 2 * kW);
  std::ofstream(path, std::ios::binary) << h;
  return true;
}

Image mirrored(const Image& a) {
  Image m = a;
  for (int y = 0; y < a.height; ++y)
    for (int x = 0; x < a.width; ++x) std::memcpy(m.pixel(a.width - 1 - x, y), a.pixel(x, y), 3);
  return m;
}

TEST(Orientation, AFlippedSformRendersAsTheMirrorImage) {
  testing::TempDir dir;
  ASSERT_TRUE(write_nifti(dir.path + "/plain.nii", false)) << "run scripts/fetch-samples.sh";
  ASSERT_TRUE(write_nifti(dir.path + "/flip.nii", true));
  for (const char* name : {"plain", "flip"}) {
    auto r = run_voltree(std::string("import ") + dir.path + "/" + name + ".nii --block 16 -q -o " + dir.path + "/" +
                         name + ".voltree");
    ASSERT_EQ(r.code, 0) << r.err;
  }
  auto render = [&](const std::string& name, const std::string& view) {
    const std::string png = dir.path + "/" + name + "_" + view + ".png";
    auto r = run_voltree("render " + dir.path + "/" + name + ".voltree --tf ct-bone --budget 0 --view " + view +
                         " --size 96x96 -o " + png);
    EXPECT_EQ(r.code, 0) << r.err;
    auto img = read_png(png);
    EXPECT_TRUE(img.ok()) << png;
    return img.ok() ? *img : Image{};
  };
  const Image flip = render("flip", "30,20,1");
  const Image plain_mirror_view = render("plain", "-30,20,1");
  const Image plain = render("plain", "30,20,1");
  // The flipped store seen from azimuth 30 is the plain one seen from -30, mirrored.
  EXPECT_LT(testing::pct_noticeable(flip, mirrored(plain_mirror_view)), 0.5);
  // And not the plain one's own image: the flip was applied (the box is not symmetric).
  EXPECT_GT(testing::pct_noticeable(flip, plain), 5.0);
}

}  // namespace
}  // namespace voltree::render
