// PNG I/O, CIELUV ΔE and the orbit camera.
#include <gtest/gtest.h>

#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <csignal>
#include <filesystem>
#include <random>

#include "render/camera.h"
#include "render/image.h"
#include "render/image_metrics.h"
#include "render_test_util.h"

namespace voltree::render {
namespace {

TEST(Image, PngRoundTrip) {
  testing::TempDir dir;
  Image img{5, 3, {}};
  for (int i = 0; i < 5 * 3 * 3; ++i) img.rgb.push_back(static_cast<uint8_t>(i * 17));
  ASSERT_TRUE(write_png(dir.path + "/a.png", img).ok());
  auto back = read_png(dir.path + "/a.png");
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->width, 5);
  EXPECT_EQ(back->height, 3);
  EXPECT_EQ(back->rgb, img.rgb);
  EXPECT_TRUE(read_png(dir.path + "/none.png").status().IsNotFound());
  EXPECT_FALSE(write_png("/nonexistent/dir/a.png", img).ok());
}

// A PNG cut short (an interrupted copy) said so: libpng's own words were "Read Error".
TEST(Image, ATruncatedPngIsSaidToEndEarly) {
  testing::TempDir dir;
  Image img{64, 64, std::vector<uint8_t>(64 * 64 * 3)};
  for (size_t i = 0; i < img.rgb.size(); ++i) img.rgb[i] = static_cast<uint8_t>((i * 7919) >> 3);
  const std::string path = dir.path + "/a.png";
  ASSERT_TRUE(write_png(path, img).ok());
  ASSERT_GT(std::filesystem::file_size(path), 200u);
  std::filesystem::resize_file(path, 200);
  auto back = read_png(path);
  ASSERT_FALSE(back.ok());
  EXPECT_NE(back.status().message().find("the file ends early"), std::string::npos) << back.status().ToString();
  EXPECT_EQ(back.status().message().find("Read Error"), std::string::npos) << back.status().ToString();
}

bool exists(const std::string& p) {
  struct stat st;
  return ::lstat(p.c_str(), &st) == 0;
}

// A PNG is written beside its target and renamed over it: a write that fails half way (here
// the file size limit, as a full disk would) leaves the old image whole and no scratch file;
// a stale scratch file is replaced, one that is not a regular file is refused.
TEST(Image, PngReplacesTheOldImageWholeOrNotAtAll) {
  testing::TempDir dir;
  const std::string path = dir.path + "/a.png", partial = path + ".partial";
  const Image old_image{4, 4, std::vector<uint8_t>(4 * 4 * 3, 200)};
  ASSERT_TRUE(write_png(path, old_image).ok());
  EXPECT_FALSE(exists(partial));

  // Noise does not compress: 256 x 256 x 3 bytes, far over the 4 KB allowed below.
  Image noise{256, 256, std::vector<uint8_t>(256 * 256 * 3)};
  std::mt19937 rng(7);
  for (auto& v : noise.rgb) v = static_cast<uint8_t>(rng());
  const pid_t pid = ::fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    std::signal(SIGXFSZ, SIG_IGN);  // write() then fails with EFBIG
    const rlimit lim{4096, 4096};
    ::setrlimit(RLIMIT_FSIZE, &lim);
    ::_exit(write_png(path, noise).ok() ? 0 : 3);
  }
  int wstatus = 0;
  ASSERT_EQ(::waitpid(pid, &wstatus, 0), pid);
  ASSERT_TRUE(WIFEXITED(wstatus));
  EXPECT_EQ(WEXITSTATUS(wstatus), 3) << "the write must fail under the size limit";
  auto back = read_png(path);
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->rgb, old_image.rgb) << "the failed write must leave the old image";
  EXPECT_FALSE(exists(partial)) << "no scratch file is left";

  // A stale scratch file (a killed writer's) is replaced; the new image lands.
  { std::FILE* f = std::fopen(partial.c_str(), "w"); std::fputs("stale", f); std::fclose(f); }
  ASSERT_TRUE(write_png(path, noise).ok());
  back = read_png(path);
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->rgb, noise.rgb);
  EXPECT_FALSE(exists(partial));

  // A directory under the scratch name is not removed, and the image is left as it was.
  std::filesystem::create_directory(partial);
  Status st = write_png(path, old_image);
  EXPECT_FALSE(st.ok());
  EXPECT_NE(st.message().find("partial"), std::string::npos) << st.ToString();
  back = read_png(path);
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->rgb, noise.rgb);
}

TEST(DeltaE, KnownColours) {
  Image a{2, 1, {0, 0, 0, 255, 255, 255}};
  Image b{2, 1, {255, 255, 255, 255, 255, 255}};
  auto d = delta_e(a, b);
  ASSERT_TRUE(d.ok());
  EXPECT_NEAR(d->per_pixel[0], 100.0, 1e-3);  // black -> white: L* 0 -> 100, u* v* 0
  EXPECT_EQ(d->per_pixel[1], 0.0f);
  EXPECT_NEAR(d->mean, 50.0, 1e-3);
  EXPECT_DOUBLE_EQ(d->pct_ge_6, 50.0);
  // One step of 8-bit grey near mid-grey is far below the threshold.
  Image g1{1, 1, {128, 128, 128}}, g2{1, 1, {129, 129, 129}};
  auto s = delta_e(g1, g2);
  ASSERT_TRUE(s.ok());
  EXPECT_GT(s->max, 0.1);
  EXPECT_LT(s->max, 1.0);
  EXPECT_FALSE(delta_e(a, g1).ok());
}

TEST(Camera, ParseView) {
  auto v = parse_view("30,-15,2.5");
  ASSERT_TRUE(v.ok());
  EXPECT_EQ(v->azimuth_deg, 30);
  EXPECT_EQ(v->elevation_deg, -15);
  EXPECT_EQ(v->zoom, 2.5);
  EXPECT_EQ(parse_view("10,20")->zoom, 1);
  for (const char* bad : {"", "10", "a,b,c", "10,20,0", "10,20,-1", "10,95,1", "1,2,3,4", "10,20,1x"})
    EXPECT_FALSE(parse_view(bad).ok()) << bad;
}

TEST(Camera, OrbitLooksAtTheCentreAndFitsTheVolume) {
  const Vec3 extent{245, 245, 162};  // the CT: 256x256x108 voxels of 0.957x0.957x1.5 mm
  for (double az : {0.0, 90.0, 200.0}) {
    const Camera cam = Camera::Orbit({az, 20, 1}, extent, 200, 100);
    const auto c = cam.project({extent.x / 2, extent.y / 2, extent.z / 2});
    EXPECT_NEAR(c.x, 100, 1e-6);
    EXPECT_NEAR(c.y, 50, 1e-6);
    // Every corner is on screen at zoom 1.
    const Camera::Rect r = cam.screen_rect({0, 0, 0}, extent);
    EXPECT_GE(r.x0, 0);
    EXPECT_LE(r.x1, 200);
    EXPECT_GT(r.x1 - r.x0, 50);
    // z is up: the top of the volume projects above its bottom.
    EXPECT_LT(cam.project({extent.x / 2, extent.y / 2, extent.z}).y,
              cam.project({extent.x / 2, extent.y / 2, 0}).y);
  }
  // Zoom 2 halves the distance to the centre.
  const Camera a = Camera::Orbit({0, 0, 1}, extent, 64, 64), b = Camera::Orbit({0, 0, 2}, extent, 64, 64);
  auto dist = [&](const Camera& c) {
    const Vec3& e = c.eye();
    return std::sqrt(std::pow(e.x - extent.x / 2, 2) + std::pow(e.y - extent.y / 2, 2) +
                     std::pow(e.z - extent.z / 2, 2));
  };
  EXPECT_NEAR(dist(a) / dist(b), 2.0, 1e-9);
  // Azimuth 0 looks from -y, 90 from +x.
  EXPECT_LT(a.eye().y, 0);
  EXPECT_GT(Camera::Orbit({90, 0, 1}, extent, 64, 64).eye().x, extent.x);
  // Straight down still has a valid basis.
  const Camera top = Camera::Orbit({0, 90, 1}, extent, 64, 64);
  EXPECT_NEAR(top.project({extent.x / 2, extent.y / 2, 0}).x, 32, 1e-6);
}

TEST(Camera, InverseViewProjection) {
  const Camera cam = Camera::Orbit({33, 12, 1.5}, {100, 80, 60}, 64, 48);
  const Mat4 id = cam.view_projection() * cam.inverse_view_projection();
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) EXPECT_NEAR(id.at(i, j), i == j ? 1 : 0, 1e-9);
}

}  // namespace
}  // namespace voltree::render
