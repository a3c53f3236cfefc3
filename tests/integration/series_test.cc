// Time series (storage/series.h): a 4-D NIfTI and a folder of volumes import as one store
// per step; `--time T` reads step T in every command and through the daemon; a series
// without --time, or a step out of range, is a clear error.
#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include "tests/nifti_test_file.h"

#include "integration/daemon_harness.h"

namespace voltree {
namespace {

using namespace testing_daemon;

constexpr int kX = 40, kY = 36, kZ = 20, kSteps = 3;

// Step t of a moving blob, i16.
std::string step_bytes(int t) {
  std::string out;
  for (int z = 0; z < kZ; ++z)
    for (int y = 0; y < kY; ++y)
      for (int x = 0; x < kX; ++x) {
        const double dx = x - 10 - 8 * t, dy = y - 18, dz = z - 10;
        const int16_t v = static_cast<int16_t>(1000 * std::exp(-(dx * dx + dy * dy + dz * dz) / 40.0) + (x * 7 + y * 3 + z) % 11);
        out.append(reinterpret_cast<const char*>(&v), 2);
      }
  return out;
}

// A 4-D NIfTI-1 (little-endian, int16, mm) of the given steps.
std::string nifti_4d(int steps) {
  testing::NiftiHeader n;
  n.ndim = 4;
  n.dims[0] = kX, n.dims[1] = kY, n.dims[2] = kZ, n.dims[3] = steps;
  n.pixdim[2] = 2;
  std::string h = testing::nifti_header(n);
  for (int t = 0; t < steps; ++t) h += step_bytes(t);
  return h;
}

std::string slurp(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

TEST(Series, A4dNiftiImportsAsOneStorePerStep) {
  TempDir dir;
  { std::ofstream(dir / "v.nii", std::ios::binary) << nifti_4d(kSteps); }
  int rc = 0;
  auto out = capture(voltree_bin() + " import " + (dir / "v.nii") + " -q --block 16 --json -o " + (dir / "s.voltree"), &rc);
  ASSERT_EQ(rc, 0) << out;
  EXPECT_EQ(nlohmann::json::parse(out)["time_steps"], kSteps);
  EXPECT_FALSE(std::filesystem::exists(dir / "s.voltree.partial"));

  // Every step reconstructs its own voxels.
  for (int t = 0; t < kSteps; ++t) {
    out = capture(voltree_bin() + " export " + (dir / "s.voltree") + " --time " + std::to_string(t) + " -o " +
                      (dir / "x.raw") + " 2>&1",
                  &rc);
    ASSERT_EQ(rc, 0) << out;
    EXPECT_TRUE(slurp(dir / "x.raw") == step_bytes(t)) << "step " << t;
  }
  // A series needs --time; a step must exist; a single store has no step 1.
  out = capture(voltree_bin() + " export " + (dir / "s.voltree") + " -o " + (dir / "y.raw") + " 2>&1", &rc);
  EXPECT_EQ(rc, 1);
  EXPECT_NE(out.find("time series of 3 steps: give --time 0..2"), std::string::npos) << out;
  // info without --time describes the series.
  out = capture(voltree_bin() + " info " + (dir / "s.voltree") + " --json", &rc);
  ASSERT_EQ(rc, 0) << out;
  auto info = nlohmann::json::parse(out);
  EXPECT_EQ(info["steps"].size(), 3u);
  EXPECT_EQ(info["raw_bytes"], 3 * kX * kY * kZ * 2);
  out = capture(voltree_bin() + " info " + (dir / "s.voltree"), &rc);
  EXPECT_EQ(rc, 0);
  EXPECT_NE(out.find("3 time steps of 40x36x20 i16"), std::string::npos) << out;
  out = capture(voltree_bin() + " hist " + (dir / "s.voltree") + " --time 3 2>&1", &rc);
  EXPECT_EQ(rc, 1);
  EXPECT_NE(out.find("out of range"), std::string::npos) << out;
  out = capture(voltree_bin() + " info " + (dir / "s.voltree/t0000.voltree") + " --time 1 2>&1", &rc);
  EXPECT_EQ(rc, 1);
  EXPECT_NE(out.find("not a time series"), std::string::npos) << out;
  out = capture(voltree_bin() + " hist " + (dir / "s.voltree") + " --time 2 --json", &rc);
  ASSERT_EQ(rc, 0) << out;
  EXPECT_EQ(nlohmann::json::parse(out)["voxels"], kX * kY * kZ);
  // verify without --time checks every step (it asked for --time), and names a damaged one.
  out = capture(voltree_bin() + " verify -q " + (dir / "s.voltree"), &rc);
  EXPECT_EQ(rc, 0) << out;
  EXPECT_NE(out.find("OK (all 3 steps)"), std::string::npos) << out;
  out = capture(voltree_bin() + " verify -q --json " + (dir / "s.voltree"), &rc);
  ASSERT_EQ(rc, 0) << out;
  auto verdict = nlohmann::json::parse(out);
  EXPECT_TRUE(verdict["ok"].get<bool>());
  EXPECT_EQ(verdict["steps"].size(), 3u);
  std::filesystem::resize_file(dir / "s.voltree/t0001.voltree/summary", 0);
  out = capture(voltree_bin() + " verify -q " + (dir / "s.voltree") + " 2>&1", &rc);
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find("t0001.voltree is damaged"), std::string::npos) << out;
  EXPECT_NE(out.find("1 of 3 steps damaged"), std::string::npos) << out;
  ASSERT_EQ(capture(voltree_bin() + " summarize " + (dir / "s.voltree/t0001.voltree"), &rc).empty(), false);
  EXPECT_EQ(rc, 0);

  // Replaced only with --force.
  out = capture(voltree_bin() + " import " + (dir / "v.nii") + " -q --block 16 -o " + (dir / "s.voltree") + " 2>&1", &rc);
  EXPECT_EQ(rc, 1) << out;
  out = capture(voltree_bin() + " import " + (dir / "v.nii") + " -q --block 16 -f -o " + (dir / "s.voltree") + " 2>&1", &rc);
  EXPECT_EQ(rc, 0) << out;
  EXPECT_FALSE(std::filesystem::exists(dir / "s.voltree.old"));

  // Something of the user's at the scratch path is refused, never removed.
  std::filesystem::create_directories(dir / "t.voltree.partial");
  { std::ofstream(dir / "t.voltree.partial/notes.txt") << "mine\n"; }
  out = capture(voltree_bin() + " import " + (dir / "v.nii") + " -q --block 16 -o " + (dir / "t.voltree") + " 2>&1", &rc);
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find("not removed"), std::string::npos) << out;
  EXPECT_TRUE(std::filesystem::exists(dir / "t.voltree.partial/notes.txt"));
}

TEST(Series, AFolderOfVolumesIsASeriesInNaturalOrder) {
  TempDir dir;
  std::filesystem::create_directories(dir / "steps");
  const char* names[kSteps] = {"vol2.nrrd", "vol9.nrrd", "vol10.nrrd"};  // name order: 10, 2, 9
  for (int t = 0; t < kSteps; ++t) {
    std::ofstream f(dir / ("steps/" + std::string(names[t])), std::ios::binary);
    f << "NRRD0004\ntype: short\ndimension: 3\nsizes: " << kX << " " << kY << " " << kZ
      << "\nendian: little\nencoding: raw\n\n"
      << step_bytes(t);
  }
  int rc = 0;
  auto out = capture(voltree_bin() + " import " + (dir / "steps") + " -q --block 16 -o " + (dir / "s.voltree") + " 2>&1", &rc);
  ASSERT_EQ(rc, 0) << out;
  // The summary gives the series' size, then the last step's own (it printed the series'
  // total under "the last step:").
  {
    const std::string step_json = capture(voltree_bin() + " info " + (dir / "s.voltree") + " --time 2 --json", &rc);
    ASSERT_EQ(rc, 0) << step_json;
    const auto series_json = nlohmann::json::parse(capture(voltree_bin() + " info " + (dir / "s.voltree") + " --json", &rc));
    char step[512], total[512];
    std::snprintf(step, sizeof step, "%s: %.2f MiB on disk", (dir / "s.voltree/t0002.voltree").c_str(),
                  nlohmann::json::parse(step_json)["file_bytes"].get<double>() / 1048576.0);
    std::snprintf(total, sizeof total, "a time series of 3 steps (--time 0..2), %.2f MiB on disk",
                  series_json["total_file_bytes"].get<double>() / 1048576.0);
    EXPECT_NE(out.find(step), std::string::npos) << step << "\n" << out;
    EXPECT_NE(out.find(total), std::string::npos) << total << "\n" << out;
  }
  out = capture(voltree_bin() + " export " + (dir / "s.voltree") + " --time 2 -o " + (dir / "x.raw") + " 2>&1", &rc);
  ASSERT_EQ(rc, 0) << out;
  EXPECT_TRUE(slurp(dir / "x.raw") == step_bytes(2)) << "step 2 is vol10";
}

// The steps of a series are one volume over time: a folder whose volumes differ in size or
// type is refused, naming both, and nothing is left at the output (it imported, and the
// viewer failed at the step that differed).
TEST(Series, StepsThatDifferInSizeOrTypeAreRefused) {
  TempDir dir;
  for (const char* kind : {"size", "type"}) {
    const std::string steps = dir / (std::string("steps-") + kind);
    std::filesystem::create_directories(steps);
    for (int t = 0; t < 2; ++t) {
      std::ofstream f(steps + "/vol" + std::to_string(t) + ".nrrd", std::ios::binary);
      const bool other = t == 1;
      const bool wide = other && std::string(kind) == "type";
      const int z = other && std::string(kind) == "size" ? kZ - 1 : kZ;
      f << "NRRD0004\ntype: " << (wide ? "int" : "short") << "\ndimension: 3\nsizes: " << kX << " " << kY << " " << z
        << "\nendian: little\nencoding: raw\n\n"
        << std::string(static_cast<size_t>(kX) * kY * z * (wide ? 4 : 2), '\1');
    }
    const std::string out_store = dir / (std::string(kind) + ".voltree");
    int rc = 0;
    auto out = capture(voltree_bin() + " import " + steps + " -q --block 16 -o " + out_store + " 2>&1", &rc);
    EXPECT_EQ(rc, 1) << kind << ": " << out;
    EXPECT_NE(out.find("step 1 is "), std::string::npos) << out;
    EXPECT_NE(out.find("must agree in size, type and spacing"), std::string::npos) << out;
    EXPECT_FALSE(std::filesystem::exists(out_store)) << kind;
    EXPECT_FALSE(std::filesystem::exists(out_store + ".partial")) << kind;
  }
}

// A folder holding one volume is that volume (it was refused as "a series of 1 volumes");
// an empty folder and a store given as the input say what they are.
TEST(Series, AFolderOfOneVolumeIsThatVolume) {
  TempDir dir;
  std::filesystem::create_directories(dir / "one");
  {
    std::ofstream f(dir / "one/vol.nrrd", std::ios::binary);
    f << "NRRD0004\ntype: short\ndimension: 3\nsizes: " << kX << " " << kY << " " << kZ
      << "\nendian: little\nencoding: raw\n\n"
      << step_bytes(1);
  }
  int rc = 0;
  auto out = capture(voltree_bin() + " import " + (dir / "one") + " -q --block 16 -o " + (dir / "one.voltree") + " 2>&1", &rc);
  ASSERT_EQ(rc, 0) << out;
  out = capture(voltree_bin() + " export " + (dir / "one.voltree") + " -o " + (dir / "x.raw") + " 2>&1", &rc);
  ASSERT_EQ(rc, 0) << out;
  EXPECT_TRUE(slurp(dir / "x.raw") == step_bytes(1));
  std::filesystem::create_directories(dir / "empty");
  out = capture(voltree_bin() + " import " + (dir / "empty") + " -q -o " + (dir / "e.voltree") + " 2>&1", &rc);
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find("is an empty folder"), std::string::npos) << out;
  out = capture(voltree_bin() + " import " + (dir / "one.voltree") + " -q -o " + (dir / "s.voltree") + " 2>&1", &rc);
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find("is a voltree store, not a volume to import"), std::string::npos) << out;
}

// Writes a 4-D NRRD of kSteps steps (the time axis last), attached raw or detached gzip.
std::string nrrd_4d_header(const std::string& kinds, const std::string& encoding, const std::string& data_file) {
  std::ostringstream h;
  h << "NRRD0004\ntype: short\ndimension: 4\nsizes: " << kX << " " << kY << " " << kZ << " " << kSteps
    << "\nendian: little\nencoding: " << encoding << "\n" << kinds
    << "space directions: (0.5,0,0) (0,0.5,0) (0,0,2) none\n" << data_file << "\n";
  return h.str();
}

TEST(Series, A4dNrrdImportsAsOneStorePerStep) {
  TempDir dir;
  std::string all;
  for (int t = 0; t < kSteps; ++t) all += step_bytes(t);
  { std::ofstream(dir / "v.nrrd", std::ios::binary) << nrrd_4d_header("kinds: domain domain domain time\n", "raw", "") << all; }
  int rc = 0;
  auto out = capture(voltree_bin() + " import " + (dir / "v.nrrd") + " -q --block 16 --json -o " + (dir / "s.voltree"), &rc);
  ASSERT_EQ(rc, 0) << out;
  EXPECT_EQ(nlohmann::json::parse(out)["time_steps"], kSteps);
  for (int t = 0; t < kSteps; ++t) {
    out = capture(voltree_bin() + " export " + (dir / "s.voltree") + " --time " + std::to_string(t) + " -q -o " +
                      (dir / "x.raw") + " 2>&1", &rc);
    ASSERT_EQ(rc, 0) << out;
    EXPECT_TRUE(slurp(dir / "x.raw") == step_bytes(t)) << "step " << t;
  }
  out = capture(voltree_bin() + " info " + (dir / "s.voltree") + " --time 1 --json", &rc);
  ASSERT_EQ(rc, 0) << out;
  EXPECT_DOUBLE_EQ(nlohmann::json::parse(out)["spacing"][2].get<double>(), 2.0);

  // Detached and gzipped, no kinds (the fourth axis is the time), the same steps.
  {
    std::ofstream(dir / "d.nhdr") << nrrd_4d_header("", "gzip", "data file: d.raw.gz\n");
    std::ofstream(dir / "d.raw", std::ios::binary) << all;
  }
  ASSERT_EQ(std::system(("gzip -n " + (dir / "d.raw")).c_str()), 0);
  out = capture(voltree_bin() + " import " + (dir / "d.nhdr") + " -q --block 16 -o " + (dir / "g.voltree") + " 2>&1", &rc);
  ASSERT_EQ(rc, 0) << out;
  out = capture(voltree_bin() + " export " + (dir / "g.voltree") + " --time 2 -q -o " + (dir / "y.raw") + " 2>&1", &rc);
  ASSERT_EQ(rc, 0) << out;
  EXPECT_TRUE(slurp(dir / "y.raw") == step_bytes(2));

  // Per-voxel components first (a vector axis) are not a time series: refused, with why.
  { std::ofstream(dir / "c.nrrd", std::ios::binary) << nrrd_4d_header("kinds: vector domain domain domain\n", "raw", "") << all; }
  out = capture(voltree_bin() + " import " + (dir / "c.nrrd") + " -q -o " + (dir / "c.voltree") + " 2>&1", &rc);
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find("time axis last"), std::string::npos) << out;
  // A short file names what the steps need.
  { std::ofstream(dir / "t.nrrd", std::ios::binary) << nrrd_4d_header("", "raw", "") << all.substr(0, all.size() - 2); }
  out = capture(voltree_bin() + " import " + (dir / "t.nrrd") + " -q -o " + (dir / "t.voltree") + " 2>&1", &rc);
  EXPECT_EQ(rc, 1) << out;
  EXPECT_NE(out.find("x 3 steps needs"), std::string::npos) << out;
}

TEST(Series, TheDaemonServesEveryStep) {
  TempDir dir;
  { std::ofstream(dir / "v.nii", std::ios::binary) << nifti_4d(kSteps); }
  int rc = 0;
  auto out = capture(voltree_bin() + " import " + (dir / "v.nii") + " -q --block 16 -o " + (dir / "s.voltree") + " 2>&1", &rc);
  ASSERT_EQ(rc, 0) << out;
  DaemonProcess d(dir, {"--mem", "32M", "--disk", "0", dir / "s.voltree"});
  ASSERT_TRUE(d.wait_ready());
  for (int t = 0; t < kSteps; ++t) {
    out = capture(voltree_bin() + " warm " + (dir / "s.voltree") + " --time " + std::to_string(t) +
                      " --levels 0-1 --json --socket " + d.socket(),
                  &rc);
    ASSERT_EQ(rc, 0) << out;
    EXPECT_GT(nlohmann::json::parse(out)["blocks"].get<int>(), 0);
  }
}

}  // namespace
}  // namespace voltree
