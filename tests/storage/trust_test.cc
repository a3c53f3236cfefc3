// Issue 13, "no command destroys, hides or misreads data": each case runs the real voltree
// binary (or the module edge it calls) on real files and LMDB stores in a temp dir.
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <limits>
#include <nlohmann/json.hpp>

#include "storage/output_path.h"
#include "storage/store.h"
#include "storage/transfer_function.h"
#include "tests/storage/storage_test_util.h"
#include "tests/nifti_test_file.h"

namespace voltree {
namespace {
namespace fs = std::filesystem;
using testing::TempDir;

struct Cmd {
  int rc = -1;
  std::string out;  // stdout and stderr together
};

Cmd run(const std::string& args) {
  Cmd r;
  FILE* f = ::popen((testing::voltree_bin() + " " + args + " 2>&1").c_str(), "r");
  if (!f) return r;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, f)) > 0) r.out.append(buf, n);
  int s = ::pclose(f);
  r.rc = WIFEXITED(s) ? WEXITSTATUS(s) : 128 + (WIFSIGNALED(s) ? WTERMSIG(s) : 0);
  return r;
}

std::string q(const std::string& p) { return "'" + p + "'"; }

// A small u8 raw volume in dir, and the import arguments for it.
std::string small_raw(const TempDir& dir, const std::string& name, uint32_t seed = 1) {
  testing::write_file(dir / name, testing::make_volume({20, 18, 16}, DataType::kU8, seed));
  return dir / name;
}
const char kRawArgs[] = " --dims 20x18x16 --type u8 --block 8 -q";

std::string text_of(const std::string& path) {
  auto b = testing::read_file(path);
  return std::string(b.begin(), b.end());
}

// ---- 2: --force replaces only a store; outputs never replace an input --------------

TEST(Trust, ForceRefusesARegularFileAndKeepsIt) {
  TempDir dir;
  const std::string in = small_raw(dir, "in.raw");
  testing::write_file(dir / "notes.txt", {'k', 'e', 'e', 'p'});
  Cmd r = run("import " + q(in) + kRawArgs + " -o " + q(dir / "notes.txt") + " --force");
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_NE(r.out.find("not a voltree store"), std::string::npos) << r.out;
  EXPECT_EQ(text_of(dir / "notes.txt"), "keep");
  // Without --force the hint does not offer --force, which would refuse it too.
  r = run("import " + q(in) + kRawArgs + " -o " + q(dir / "notes.txt"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_EQ(r.out.find("use --force"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("is not a voltree store: not replaced"), std::string::npos) << r.out;
  EXPECT_EQ(text_of(dir / "notes.txt"), "keep");
}

TEST(Trust, ForceRefusesAnUnrelatedDirectoryAndKeepsIt) {
  TempDir dir;
  const std::string in = small_raw(dir, "in.raw");
  fs::create_directories(dir / "photos");
  testing::write_file(dir / "photos/a.jpg", {'x'});
  Cmd r = run("import " + q(in) + kRawArgs + " -o " + q(dir / "photos") + " --force");
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_NE(r.out.find("not a voltree store"), std::string::npos) << r.out;
  EXPECT_TRUE(fs::exists(dir / "photos/a.jpg"));
}

TEST(Trust, ForceRefusesAFifoAndASymlink) {
  TempDir dir;
  const std::string in = small_raw(dir, "in.raw");
  ASSERT_EQ(::mkfifo((dir / "fifo").c_str(), 0644), 0);
  Cmd r = run("import " + q(in) + kRawArgs + " -o " + q(dir / "fifo") + " --force");
  EXPECT_EQ(r.rc, 1) << r.out;
  struct stat st;
  ASSERT_EQ(::lstat((dir / "fifo").c_str(), &st), 0);
  EXPECT_TRUE(S_ISFIFO(st.st_mode));
  // A symlink to a store is not a store itself: the link would be replaced.
  ASSERT_EQ(run("import " + q(in) + kRawArgs + " -o " + q(dir / "s.voltree")).rc, 0);
  fs::create_symlink(dir / "s.voltree", dir / "link.voltree");
  r = run("import " + q(in) + kRawArgs + " -o " + q(dir / "link.voltree") + " --force");
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_TRUE(fs::is_symlink(dir / "link.voltree"));
}

TEST(Trust, TheInputIsNeverTheOutput) {
  TempDir dir;
  const std::string in = small_raw(dir, "in.raw");
  const auto before = testing::read_file(in);
  Cmd r = run("import " + q(in) + kRawArgs + " -o " + q(in) + " --force");
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_NE(r.out.find("input"), std::string::npos) << r.out;
  EXPECT_EQ(testing::read_file(in), before);
  // The same file by another name (a hard link) and by a relative path.
  ASSERT_EQ(::link(in.c_str(), (dir / "alias.raw").c_str()), 0);
  r = run("import " + q(in) + kRawArgs + " -o " + q(dir / "alias.raw") + " --force");
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_EQ(testing::read_file(in), before);

  // The input inside the store it would replace.
  ASSERT_EQ(run("import " + q(in) + kRawArgs + " -o " + q(dir / "s.voltree")).rc, 0);
  fs::copy_file(in, dir / "s.voltree/inside.raw");
  r = run("import " + q(dir / "s.voltree/inside.raw") + kRawArgs + " -o " + q(dir / "s.voltree") + " --force");
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_NE(r.out.find("input"), std::string::npos) << r.out;
  EXPECT_EQ(testing::read_file(dir / "s.voltree/inside.raw"), before);
  // A NRRD header's detached data file counts as an input too.
  fs::create_directories(dir / "d");
  fs::copy_file(in, dir / "d/data.raw");
  testing::write_file(dir / "d/h.nhdr", [] {
    std::string h = "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 20 18 16\nencoding: raw\ndata file: data.raw\n";
    return std::vector<char>(h.begin(), h.end());
  }());
  r = run("import " + q(dir / "d/h.nhdr") + " --block 8 -q -o " + q(dir / "d/data.raw") + " --force");
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_EQ(testing::read_file(dir / "d/data.raw"), before);
}

TEST(Trust, ForceReplacesAStoreAndLeavesNothingBeside) {
  TempDir dir;
  const std::string a = small_raw(dir, "a.raw", 1), b = small_raw(dir, "b.raw", 2);
  ASSERT_EQ(run("import " + q(a) + kRawArgs + " -o " + q(dir / "s.voltree")).rc, 0);
  Cmd r = run("import " + q(b) + kRawArgs + " -o " + q(dir / "s.voltree"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_NE(r.out.find("--force"), std::string::npos) << r.out;
  r = run("import " + q(b) + kRawArgs + " -o " + q(dir / "s.voltree") + " --force");
  ASSERT_EQ(r.rc, 0) << r.out;
  auto s = Store::Open(dir / "s.voltree");
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_EQ((*s)->meta().source, b);
  // No scratch directory and no old store left behind.
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir.path())) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  EXPECT_EQ(names, (std::vector<std::string>{"a.raw", "b.raw", "s.voltree"}));
  // The export round-trips b: the new store is complete.
  r = run("export " + q(dir / "s.voltree") + " -q -o " + q(dir / "out.raw"));
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_EQ(testing::read_file(dir / "out.raw"), testing::read_file(b));
}

TEST(Trust, ScratchPathsThatAreNotOursAreNeitherUsedNorDeleted) {
  TempDir dir;
  const std::string in = small_raw(dir, "in.raw");
  for (const char* scratch : {"s.voltree.partial", "s.voltree.levels"}) {
    fs::create_directories(dir / scratch);
    testing::write_file(dir / (std::string(scratch) + "/thesis.tex"), {'t'});
    Cmd r = run("import " + q(in) + kRawArgs + " -o " + q(dir / "s.voltree"));
    EXPECT_EQ(r.rc, 1) << scratch << ": " << r.out;
    EXPECT_TRUE(fs::exists(dir / (std::string(scratch) + "/thesis.tex"))) << scratch;
    EXPECT_FALSE(fs::exists(dir / "s.voltree")) << scratch;
    fs::remove_all(dir / scratch);
  }
  // A leftover of a killed import (LMDB files only) is cleared.
  fs::create_directories(dir / "s.voltree.partial");
  testing::write_file(dir / "s.voltree.partial/data.mdb", {'x'});
  Cmd r = run("import " + q(in) + kRawArgs + " -o " + q(dir / "s.voltree"));
  EXPECT_EQ(r.rc, 0) << r.out;
  EXPECT_FALSE(fs::exists(dir / "s.voltree.partial"));
}

// Two imports to one path at once (two shells, two users of a workstation): the second
// took the first one's PATH.partial for a leftover and deleted it, and both failed with
// "level file: short read" and "No such file or directory". Now the second is refused with
// the reason and the first goes on; once the first is gone, its leftover is cleared.
TEST(Trust, ASecondImportOfTheSamePathIsRefusedWhileTheFirstBuilds) {
  TempDir dir;
  const std::string in = small_raw(dir, "in.raw");
  {
    auto first = StoreWriter::Create(dir / "s.voltree", /*overwrite=*/false);
    ASSERT_TRUE(first.ok()) << first.status().ToString();
    ASSERT_TRUE(fs::is_directory(dir / "s.voltree.partial"));
    Cmd r = run("import " + q(in) + kRawArgs + " -o " + q(dir / "s.voltree"));
    EXPECT_EQ(r.rc, 1) << r.out;
    EXPECT_NE(r.out.find("another import is building it"), std::string::npos) << r.out;
    EXPECT_TRUE(fs::is_directory(dir / "s.voltree.partial"));
    std::error_code ec;
    EXPECT_FALSE(fs::is_empty(dir / "s.voltree.partial", ec)) << "the first import's files are kept";
    EXPECT_FALSE(fs::exists(dir / "s.voltree"));
  }
  Cmd r = run("import " + q(in) + kRawArgs + " -o " + q(dir / "s.voltree"));
  EXPECT_EQ(r.rc, 0) << r.out;
  EXPECT_FALSE(fs::exists(dir / "s.voltree.partial"));
}

// render -o STORE/data.mdb overwrote the store it had just read with a PNG (and hist -o,
// errors --nodes likewise): their outputs are checked as export's, before any work.
TEST(Trust, ImagesAndTablesAreNeverWrittenOverTheStore) {
  TempDir dir;
  const std::string in = small_raw(dir, "in.raw");
  ASSERT_EQ(run("import " + q(in) + kRawArgs + " -o " + q(dir / "s.voltree")).rc, 0);
  const std::string store = q(dir / "s.voltree"), inside = q(dir / "s.voltree/data.mdb");
  const std::string png_inside = q(dir / "s.voltree/x.png");  // -o data.mdb is a usage error now: not .png
  const auto bytes = testing::read_file(dir / "s.voltree/data.mdb");
  for (const std::string& cmd : {"render " + store + " --tf ct-bone --size 16x16 -o " + png_inside,
                                 "hist " + store + " -o " + png_inside,
                                 "errors " + store + " --tf ct-bone --repeat 1 --nodes " + inside,
                                 "render " + store + " --tf ct-bone --size 16x16 -o /dev/null"}) {
    Cmd r = run(cmd);
    EXPECT_EQ(r.rc, 1) << cmd << ": " << r.out;
    EXPECT_NE(r.out.find("refusing"), std::string::npos) << cmd << ": " << r.out;
    EXPECT_TRUE(testing::read_file(dir / "s.voltree/data.mdb") == bytes) << cmd << " changed the store";
    EXPECT_FALSE(fs::exists(dir / "s.voltree/x.png")) << cmd;
  }
  for (const std::string& cmd : {"render " + store + " --tf ct-bone --size 16x16 -o " + inside, "hist " + store + " -o " + inside}) {
    Cmd r = run(cmd);
    EXPECT_EQ(r.rc, 2) << cmd << ": " << r.out;
    EXPECT_TRUE(testing::read_file(dir / "s.voltree/data.mdb") == bytes) << cmd << " changed the store";
  }
  EXPECT_EQ(run("verify " + store).rc, 0);
}

TEST(Trust, ExportRefusesANonRegularOutputAndTheStoreItself) {
  TempDir dir;
  const std::string in = small_raw(dir, "in.raw");
  ASSERT_EQ(run("import " + q(in) + kRawArgs + " -o " + q(dir / "s.voltree")).rc, 0);
  fs::create_directories(dir / "adir");
  Cmd r = run("export " + q(dir / "s.voltree") + " -q -o " + q(dir / "adir"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_TRUE(fs::is_directory(dir / "adir"));
  ASSERT_EQ(::mkfifo((dir / "fifo").c_str(), 0644), 0);
  r = run("export " + q(dir / "s.voltree") + " -q -o " + q(dir / "fifo"));
  EXPECT_EQ(r.rc, 1) << r.out;
  // Into the store's own directory, over its data file.
  const auto data_before = testing::read_file(dir / "s.voltree/data.mdb");
  r = run("export " + q(dir / "s.voltree") + " -q -o " + q(dir / "s.voltree/data.mdb"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_EQ(testing::read_file(dir / "s.voltree/data.mdb"), data_before);
  r = run("export " + q(dir / "s.voltree") + " -q -o " + q(dir / "s.voltree/new.raw"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_FALSE(fs::exists(dir / "s.voltree/new.raw"));
  EXPECT_TRUE(Store::Open(dir / "s.voltree").ok());
}

// A store whose root coefficients are garbage: every export of it fails part-way.
void write_broken_store(const std::string& path) {
  auto w = StoreWriter::Create(path, false);
  ASSERT_TRUE(w.ok()) << w.status().ToString();
  StoreMeta m;
  m.dims = {16, 16, 16};
  m.block = {8, 8, 8};
  Layout L(m.dims, m.block);
  m.levels = L.levels();
  m.dtype = DataType::kU8;
  m.quantizer = Quantizer::Identity();
  m.value_max = 255;
  m.nodes = L.node_count();
  for (int l = 0; l < L.levels(); ++l)
    for (NodeId n : L.level_nodes(l)) {
      NodeRecord r;
      r.valid_voxels = static_cast<uint64_t>(L.valid_tile(n).size().count());
      ASSERT_TRUE((*w)->put_node(n, r).ok());
      ASSERT_TRUE((*w)->put_coefficients(n, std::string(40, '\x7f')).ok());
    }
  ASSERT_TRUE((*w)->Finish(m).ok());
}

TEST(Trust, AFailedExportLeavesTheOldOutputAndNoPartialFile) {
  TempDir dir;
  write_broken_store(dir / "broken.voltree");
  testing::write_file(dir / "out.raw", {'o', 'l', 'd'});
  Cmd r = run("export " + q(dir / "broken.voltree") + " -q -o " + q(dir / "out.raw"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_EQ(text_of(dir / "out.raw"), "old");
  EXPECT_FALSE(fs::exists(dir / "out.raw.partial"));
  r = run("export " + q(dir / "broken.voltree") + " -q -o " + q(dir / "new.raw"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_FALSE(fs::exists(dir / "new.raw"));
  EXPECT_FALSE(fs::exists(dir / "new.raw.partial"));
}

// An export never replaces the volume its store was imported from (a level's export over
// it turned the 14 MB CT into 28 KB).
TEST(Trust, AnExportNeverReplacesTheStoresSource) {
  TempDir dir;
  const std::string in = small_raw(dir, "in.raw");
  ASSERT_EQ(run("import " + q(in) + kRawArgs + " -o " + q(dir / "s.voltree")).rc, 0);
  const std::string before = text_of(in);
  Cmd r = run("export " + q(dir / "s.voltree") + " -q --level 0 -o " + q(in));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_NE(r.out.find("imported from"), std::string::npos) << r.out;
  EXPECT_EQ(text_of(in), before);
  EXPECT_EQ(run("export " + q(dir / "s.voltree") + " -q -o " + q(dir / "copy.raw")).rc, 0);
  EXPECT_EQ(text_of(dir / "copy.raw"), before);
}

// A mistyped -o creates no folders: the store's folder must exist.
TEST(Trust, AnImportIntoAMissingFolderCreatesNone) {
  TempDir dir;
  const std::string in = small_raw(dir, "in.raw");
  Cmd r = run("import " + q(in) + kRawArgs + " -o " + q(dir / "no/such/s.voltree"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_NE(r.out.find("does not exist"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(dir / "no"));
}

TEST(Trust, SynthReplacesOnlyRegularFiles) {
  TempDir dir;
  fs::create_directories(dir / "v.raw");
  Cmd r = run("synth noise --dims 8x8x8 -q -o " + q(dir / "v.raw"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_TRUE(fs::is_directory(dir / "v.raw"));
  ASSERT_EQ(::mkfifo((dir / "w.nhdr").c_str(), 0644), 0);
  r = run("synth noise --dims 8x8x8 -q -o " + q(dir / "w.raw"));
  EXPECT_EQ(r.rc, 1) << r.out;
  struct stat st;
  ASSERT_EQ(::lstat((dir / "w.nhdr").c_str(), &st), 0);
  EXPECT_TRUE(S_ISFIFO(st.st_mode));
  // A stale partial that is a symlink is not written through.
  testing::write_file(dir / "victim", {'v'});
  fs::create_symlink(dir / "victim", dir / "x.raw.partial");
  r = run("synth noise --dims 8x8x8 -q -o " + q(dir / "x.raw"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_EQ(text_of(dir / "victim"), "v");
  r = run("synth noise --dims 8x8x8 -q -o " + q(dir / "ok.raw"));
  EXPECT_EQ(r.rc, 0) << r.out;
  r = run("synth noise --dims 8x8x8 -q -o " + q(dir / "ok.raw"));  // a regular file: replaced
  EXPECT_EQ(r.rc, 0) << r.out;
  // Where no file can be made, that is what is said (it was "needs 0.00 GiB, only 0.00 GiB
  // free" for /proc), naming the output, not its scratch name.
  r = run("synth noise --dims 8x8x8 -q -o " + q(dir / "no/such.raw"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_NE(r.out.find("cannot create " + (dir / "no/such.raw") + ": "), std::string::npos) << r.out;
}

TEST(Trust, OutputPathChecks) {
  TempDir dir;
  testing::write_file(dir / "f", {'x'});
  fs::create_directories(dir / "d/e");
  EXPECT_TRUE(check_output_file(dir / "f", "-o").ok());
  EXPECT_TRUE(check_output_file(dir / "none", "-o").ok());
  EXPECT_TRUE(check_output_file(dir / "d", "-o").IsInvalidArgument());
  EXPECT_TRUE(check_output_file("/dev/null", "-o").IsInvalidArgument());
  EXPECT_TRUE(same_or_inside(dir / "f", dir / "f"));
  EXPECT_TRUE(same_or_inside(dir / "d/e", dir / "d"));
  EXPECT_TRUE(same_or_inside(dir / "d/../f", dir.path()));
  EXPECT_FALSE(same_or_inside(dir / "d", dir / "d/e"));
  EXPECT_FALSE(same_or_inside(dir / "f", dir / "none"));
  EXPECT_TRUE(check_not_an_input({dir / "d"}, dir / "d/e/new.raw").IsInvalidArgument());
  EXPECT_TRUE(check_not_an_input({dir / "f"}, dir / "d/new.raw").ok());
  // A folder of new files (compare -o, view --screenshots) is never a store, the inputs'
  // or another (compare -o OTHER.voltree wrote 15 files into it).
  testing::write_file(dir / "d/data.mdb", {'m'});
  EXPECT_TRUE(check_folder_outside_inputs({}, dir / "d", "-o").IsInvalidArgument());
  EXPECT_TRUE(check_folder_outside_inputs({}, dir / "d/e/new", "-o").IsInvalidArgument());
  EXPECT_TRUE(check_folder_outside_inputs({}, dir / "results", "-o").ok());
}

// ---- 3: non-finite f32 voxels --------------------------------------------------------

TEST(Trust, NonFiniteFloatVoxelsAreStoredExactlyAndEveryCommandOpensTheStore) {
  TempDir dir;
  const Dims3 d{20, 18, 16};
  auto bytes = testing::make_volume(d, DataType::kF32, 3);
  float* v = reinterpret_cast<float*>(bytes.data());
  v[5 * 20 * 18 + 7 * 20 + 9] = std::numeric_limits<float>::infinity();
  v[100] = -std::numeric_limits<float>::infinity();
  v[2000] = std::numeric_limits<float>::quiet_NaN();
  testing::write_file(dir / "f.raw", bytes);
  const std::string store = dir / "f.voltree";
  Cmd r = run("import " + q(dir / "f.raw") + " --dims 20x18x16 --type f32 --block 8 -q -o " + q(store));
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("3 non-finite"), std::string::npos) << r.out;

  r = run("info " + q(store) + " --json");
  ASSERT_EQ(r.rc, 0) << r.out;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["nonfinite_voxels"], 3);
  ASSERT_TRUE(j["value_max"].is_number());
  ASSERT_TRUE(j["value_min"].is_number());
  EXPECT_LT(j["value_max"].get<double>(), 1e6);
  r = run("info " + q(store));
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("non-finite"), std::string::npos) << r.out;

  r = run("export " + q(store) + " -q -o " + q(dir / "back.raw"));
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_EQ(testing::read_file(dir / "back.raw"), bytes);  // bit-exact, Inf and NaN included

  r = run("errors " + q(store) + " --tf mri --json");
  EXPECT_EQ(r.rc, 0) << r.out;

  auto s = Store::Open(store);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  Status it = (*s)->for_each_node([](NodeId n, const NodeRecord& rec) {
    EXPECT_TRUE(std::isfinite(rec.mean) && std::isfinite(rec.min) && std::isfinite(rec.max)) << n.ToString();
    EXPECT_TRUE(std::isfinite(rec.mse) && std::isfinite(rec.mse_error)) << n.ToString();
    return Status::Ok();
  });
  EXPECT_TRUE(it.ok()) << it.ToString();
}

TEST(Trust, RenderOpensAStoreWithNonFiniteVoxels) {
  TempDir dir;
  auto bytes = testing::make_volume({16, 16, 16}, DataType::kF32, 4);
  reinterpret_cast<float*>(bytes.data())[77] = std::numeric_limits<float>::infinity();
  testing::write_file(dir / "f.raw", bytes);
  ASSERT_EQ(run("import " + q(dir / "f.raw") + " --dims 16x16x16 --type f32 --block 8 -q -o " + q(dir / "f.voltree")).rc, 0);
  Cmd r = run("render " + q(dir / "f.voltree") + " --tf mri --budget 0 --size 32x32 -o " + q(dir / "f.png"));
  if (r.out.find("EGL") != std::string::npos || r.out.find("OpenGL") != std::string::npos)
    GTEST_SKIP() << "no GL here: " << r.out;
  EXPECT_EQ(r.rc, 0) << r.out;
}

TEST(Trust, MetaWithNullOrWrongFieldsIsAClearCorruption) {
  StoreMeta m;
  m.dims = {4, 4, 4};
  m.levels = 1;
  m.quantizer = Quantizer::Identity();
  auto j = nlohmann::json::parse(store_meta_to_json(m));
  StoreMeta out;
  ASSERT_TRUE(store_meta_from_json(j.dump(), &out).ok());
  auto expect = [&](nlohmann::json bad, const std::string& needle) {
    Status s = store_meta_from_json(bad.dump(), &out);
    EXPECT_TRUE(s.IsCorruption()) << needle << ": " << s.ToString();
    EXPECT_NE(s.message().find(needle), std::string::npos) << s.message();
  };
  auto k = j;
  k["value_max"] = nullptr;  // what nlohmann writes for +Inf
  expect(k, "value_max is null");
  k = j;
  k["dims"] = "4x4x4";
  expect(k, "dims");
  k = j;
  k.erase("levels");
  expect(k, "levels is missing");
  k = j;
  k["quantize"] = 3;
  expect(k, "quantize.mode");
  k = j;
  k["spacing"] = {1, "a", 1};
  expect(k, "spacing");
  EXPECT_TRUE(store_meta_from_json(j.dump().substr(0, 30), &out).IsCorruption());
  EXPECT_TRUE(store_meta_from_json("[1e999]", &out).IsCorruption());
  EXPECT_TRUE(store_meta_from_json("", &out).IsCorruption());
  // A source name that is not UTF-8 is written, not thrown on.
  m.source = "scan\xff.raw";
  EXPECT_TRUE(store_meta_from_json(store_meta_to_json(m), &out).ok());
}

// ---- 4: no JSON input aborts a command -----------------------------------------------

TEST(Trust, TransferFunctionJsonNeverThrows) {
  const char* bad[] = {
      R"([{"RGBPoints": [1e999, 0, 0, 0, 1, 1, 1, 1]}])",
      R"([{"RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1], "Points": [0, 1e999, 0.5, 0]}])",
      R"({"RGBPoints": "0 0 0 0"})",
      R"({"RGBPoints": [0, "r", 0, 0]})",
      R"({"RGBPoints": [0, 0, 0, 0], "Points": {"a": 1}})",
      R"({"RGBPoints": [0, 0, 0, 0], "ColorSpace": 3})",
      R"({"RGBPoints": [0, 0, 0, 0], "Points": [null, 0, 0.5, 0]})",
      R"({"Points": [0, 0, 0.5, 0]})",
      R"([{"RGBPoints": [0, 0, 0, 0, 1, 1)",
      R"([])",
      R"(42)",
      R"({"RGBPoints": [0, 0, 0, 0, 1, 1, 1, 1], "Name": 7, "RGBPoints": [[0]]})",
      "",
  };
  for (const char* text : bad) {
    auto tf = TransferFunction::ParseParaView(text, "tf.json");
    EXPECT_FALSE(tf.ok()) << text;
    if (!tf.ok()) {
      EXPECT_TRUE(tf.status().IsInvalidArgument()) << text << ": " << tf.status().ToString();
    }
  }
}

TEST(Trust, CommandsReportABadTransferFunctionInsteadOfAborting) {
  TempDir dir;
  const std::string in = small_raw(dir, "in.raw");
  ASSERT_EQ(run("import " + q(in) + kRawArgs + " -o " + q(dir / "s.voltree")).rc, 0);
  const std::string tfs[] = {R"([{"RGBPoints": [1e999, 0, 0, 0, 1, 1, 1, 1]}])", R"({"RGBPoints": [0, "r", 0, 0]})",
                             R"([{"RGBPoints": [0, 0)", R"({"Name": "no points"})"};
  for (const std::string& t : tfs) {
    testing::write_file(dir / "tf.json", std::vector<char>(t.begin(), t.end()));
    for (const std::string cmd : {"errors", "render"}) {
      Cmd r = run(cmd + " " + q(dir / "s.voltree") + " --tf " + q(dir / "tf.json") +
                  (cmd == "render" ? " --size 16x16 --socket " + q(dir / "none.sock") + " -o " + q(dir / "x.png") : ""));
      EXPECT_EQ(r.rc, 1) << cmd << " " << t << ": " << r.out;
      EXPECT_NE(r.out.find("tf.json"), std::string::npos) << r.out;
    }
  }
}

// ---- 5: NIfTI scl_slope / scl_inter --------------------------------------------------

std::string nifti_file(Dims3 d, float slope, float inter, const float pixdim[3], const std::vector<int16_t>& vox) {
  testing::NiftiHeader n;
  n.dims[0] = static_cast<int>(d.x), n.dims[1] = static_cast<int>(d.y), n.dims[2] = static_cast<int>(d.z);
  n.pixdim[0] = pixdim[0], n.pixdim[1] = pixdim[1], n.pixdim[2] = pixdim[2];
  n.slope = slope, n.inter = inter;
  return testing::nifti_header(n) + std::string(reinterpret_cast<const char*>(vox.data()), vox.size() * 2);
}

std::vector<int16_t> ramp(Dims3 d) {
  std::vector<int16_t> v(static_cast<size_t>(d.count()));
  for (size_t i = 0; i < v.size(); ++i) v[i] = static_cast<int16_t>(static_cast<int>(i % 700) - 100);
  return v;
}

void write_text(const std::string& path, const std::string& s) { testing::write_file(path, std::vector<char>(s.begin(), s.end())); }

TEST(Trust, NiftiScalingIsRecordedShownAndAppliedToTransferFunctions) {
  TempDir dir;
  const Dims3 d{16, 12, 10};
  const float px[3] = {0.5f, 0.5f, 2};
  const auto vox = ramp(d);
  write_text(dir / "s.nii", nifti_file(d, 2.0f, -1000.0f, px, vox));
  const std::string store = dir / "s.voltree";
  Cmd r = run("import " + q(dir / "s.nii") + " --block 8 -q -o " + q(store));
  ASSERT_EQ(r.rc, 0) << r.out;
  auto s = Store::Open(store);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_EQ((*s)->meta().scale_slope, 2.0);
  EXPECT_EQ((*s)->meta().scale_inter, -1000.0);
  EXPECT_EQ((*s)->meta().value_min, -100);  // stored units: the voxels as in the file
  EXPECT_EQ((*s)->meta().value_max, 599);
  s->reset();

  r = run("export " + q(store) + " -q -o " + q(dir / "back.raw"));
  ASSERT_EQ(r.rc, 0) << r.out;
  const auto back = testing::read_file(dir / "back.raw");
  ASSERT_EQ(back.size(), vox.size() * 2);
  EXPECT_EQ(0, std::memcmp(back.data(), vox.data(), back.size()));  // lossless, unscaled

  r = run("info " + q(store) + " --json");
  ASSERT_EQ(r.rc, 0) << r.out;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["scale"]["slope"], 2.0);
  EXPECT_EQ(j["scale"]["inter"], -1000.0);
  EXPECT_EQ(j["value_min"], -1200.0);  // data units
  EXPECT_EQ(j["value_max"], 198.0);
  EXPECT_EQ(j["stored_value_min"], -100.0);
  r = run("info " + q(store));
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("values -1200..198"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("data = 2 * stored + -1000"), std::string::npos) << r.out;

  // Slope 0 means no scaling (NIfTI); the identity is recorded.
  write_text(dir / "z.nii", nifti_file(d, 0.0f, 50.0f, px, vox));
  ASSERT_EQ(run("import " + q(dir / "z.nii") + " --block 8 -q -o " + q(dir / "z.voltree")).rc, 0);
  auto z = Store::Open(dir / "z.voltree");
  ASSERT_TRUE(z.ok());
  EXPECT_EQ((*z)->meta().scale_slope, 1.0);
  EXPECT_EQ((*z)->meta().scale_inter, 0.0);

  // A TF in data units, mapped to stored units: data 0 is stored 500.
  auto tf = TransferFunction::FromPoints({{-1000, 0, 0, 0}, {0, 1, 1, 1}}, {{-1000, 0, 0.5, 0}, {0, 1, 0.5, 0}});
  ASSERT_TRUE(tf.ok());
  TransferFunction st = tf->in_stored_units(2, -1000);
  EXPECT_DOUBLE_EQ(st.domain_min(), 0);
  EXPECT_DOUBLE_EQ(st.domain_max(), 500);
  for (double stored : {0.0, 100.0, 250.0, 499.0}) {
    EXPECT_FLOAT_EQ(st.sample(stored).a, tf->sample(2 * stored - 1000).a) << stored;
    EXPECT_FLOAT_EQ(st.sample(stored).r, tf->sample(2 * stored - 1000).r) << stored;
  }
  TransferFunction neg = tf->in_stored_units(-2, 0);  // data = -2 * stored
  for (double stored : {0.0, 100.0, 250.0, 499.0})
    EXPECT_FLOAT_EQ(neg.sample(stored).a, tf->sample(-2 * stored).a) << stored;
  EXPECT_DOUBLE_EQ(tf->in_stored_units(0, 7).domain_max(), 0);  // slope 0: unchanged
}

TEST(Trust, OlderStoresReadAsUnscaled) {
  auto s = Store::Open(std::string(VOLTREE_SOURCE_DIR) + "/tests/data/ct_crop_format2.voltree");
  if (!s.ok()) GTEST_SKIP() << s.status().ToString();
  EXPECT_EQ((*s)->meta().scale_slope, 1.0);
  EXPECT_EQ((*s)->meta().scale_inter, 0.0);
  EXPECT_EQ((*s)->meta().nonfinite_voxels, 0);
}

// ---- 6: read-only stores -------------------------------------------------------------

TEST(Trust, AStoreWhoseLockFileCannotBeWrittenStillOpens) {
  TempDir dir;
  const std::string in = small_raw(dir, "in.raw");
  const std::string store = dir / "s.voltree";
  ASSERT_EQ(run("import " + q(in) + kRawArgs + " -o " + q(store)).rc, 0);
  // lock.mdb a directory: it cannot be opened for writing by anyone, root included (EISDIR),
  // as it cannot for another user's store (EACCES) or on a read-only mount (EROFS).
  fs::remove(store + "/lock.mdb");
  fs::create_directories(store + "/lock.mdb");
  ::chmod((store + "/data.mdb").c_str(), 0444);
  ::chmod(store.c_str(), 0555);
  Cmd info = run("info " + q(store) + " --json");
  Cmd exp = run("export " + q(store) + " -q -o " + q(dir / "back.raw"));
  ::chmod(store.c_str(), 0755);
  ASSERT_EQ(info.rc, 0) << info.out;
  EXPECT_EQ(nlohmann::json::parse(info.out)["dims"], nlohmann::json({20, 18, 16}));
  ASSERT_EQ(exp.rc, 0) << exp.out;
  EXPECT_EQ(testing::read_file(dir / "back.raw"), testing::read_file(in));
}

// ---- 8: reader messages and warnings -------------------------------------------------

std::string gzip(const std::string& in) {
  uLongf cap = compressBound(static_cast<uLong>(in.size())) + 64;
  std::string out(cap, '\0');
  z_stream zs{};
  deflateInit2(&zs, 6, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY);
  zs.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(in.data()));
  zs.avail_in = static_cast<uInt>(in.size());
  zs.next_out = reinterpret_cast<Bytef*>(out.data());
  zs.avail_out = static_cast<uInt>(out.size());
  deflate(&zs, Z_FINISH);
  out.resize(zs.total_out);
  deflateEnd(&zs);
  return out;
}

// The gzip trailer is CRC-32 then ISIZE (8 bytes at the end): a flipped CRC bit leaves
// every voxel decodable.
std::string bad_crc(std::string gz) {
  gz[gz.size() - 8] = static_cast<char>(gz[gz.size() - 8] ^ 1);
  return gz;
}

TEST(Trust, AGzipChecksumMismatchIsCalledAChecksumError) {
  TempDir dir;
  const Dims3 d{16, 12, 10};
  const auto vox = ramp(d);
  const std::string data(reinterpret_cast<const char*>(vox.data()), vox.size() * 2);
  write_text(dir / "v.nrrd", "NRRD0004\ntype: short\ndimension: 3\nsizes: 16 12 10\nencoding: gzip\nendian: little\n\n" +
                                 bad_crc(gzip(data)));
  Cmd r = run("import " + q(dir / "v.nrrd") + " --block 8 -q -o " + q(dir / "a.voltree"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_NE(r.out.find("checksum"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("truncated"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("short"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(dir / "a.voltree"));

  const float px[3] = {1, 1, 1};
  write_text(dir / "v.nii.gz", bad_crc(gzip(nifti_file(d, 1, 0, px, vox))));
  r = run("import " + q(dir / "v.nii.gz") + " --block 8 -q -o " + q(dir / "b.voltree"));
  EXPECT_EQ(r.rc, 1) << r.out;
  EXPECT_NE(r.out.find("checksum"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("truncated"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(dir / "b.voltree"));

  // The intact files import.
  write_text(dir / "ok.nii.gz", gzip(nifti_file(d, 1, 0, px, vox)));
  r = run("import " + q(dir / "ok.nii.gz") + " --block 8 -q -o " + q(dir / "c.voltree"));
  EXPECT_EQ(r.rc, 0) << r.out;
}

// Read in one piece larger than zlib's buffer (decoded straight into the caller's buffer),
// a bad CRC is still a checksum error. (zlib checks the trailer as soon as its bytes are
// in its input buffer; the reader's check after the last plane covers a trailer that is
// not yet read in when the data ends.)
TEST(Trust, AChecksumMismatchIsFoundWhenTheLastPlaneIsRead) {
  TempDir dir;
  const Dims3 d{128, 128, 64};
  std::vector<char> v = testing::make_volume(d, DataType::kU8, 9);
  const std::string data(v.begin(), v.end());
  const std::string hdr = "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 128 128 64\nencoding: gzip\n\n";
  write_text(dir / "bad.nrrd", hdr + bad_crc(gzip(data)));
  write_text(dir / "ok.nrrd", hdr + gzip(data));
  std::vector<char> buf(data.size());
  auto ok = open_volume(dir / "ok.nrrd", RawOptions{});
  ASSERT_TRUE(ok.ok()) << ok.status().ToString();
  Status s = (*ok)->read_planes(0, d.z, buf.data());
  EXPECT_TRUE(s.ok()) << s.ToString();
  EXPECT_EQ(buf, v);
  auto bad = open_volume(dir / "bad.nrrd", RawOptions{});
  ASSERT_TRUE(bad.ok()) << bad.status().ToString();
  s = (*bad)->read_planes(0, d.z, buf.data());
  EXPECT_TRUE(s.IsCorruption()) << s.ToString();
  EXPECT_NE(s.message().find("checksum"), std::string::npos) << s.message();
}

// The NIfTI orientation (issue 20 item 3): the sform and qform are kept in the store's meta
// and shown by `voltree info` (tests/render/orientation_test.cc renders by it). A store of
// another input has none.
TEST(Trust, NiftiOrientationIsKeptAndShown) {
  TempDir dir;
  const Dims3 d{16, 12, 10};
  const float px[3] = {0.5f, 0.5f, 2.0f};
  std::string f = nifti_file(d, 1, 0, px, ramp(d));
  const int16_t qcode = 1, scode = 4;  // scanner, MNI
  f.replace(252, 2, std::string(reinterpret_cast<const char*>(&qcode), 2));
  f.replace(254, 2, std::string(reinterpret_cast<const char*>(&scode), 2));
  const float srow[12] = {-0.5f, 0, 0, 90, 0, 0.5f, 0, -126, 0, 0, 2, -72};  // x flipped: LAS
  f.replace(280, 48, std::string(reinterpret_cast<const char*>(srow), 48));
  write_text(dir / "o.nii", f);  // quatern b, c, d 0 and qfac 0 (read as 1): the qform is diag(pixdim)
  Cmd r = run("import " + q(dir / "o.nii") + " --block 8 -q -o " + q(dir / "o.voltree"));
  ASSERT_EQ(r.rc, 0) << r.out;
  auto s = Store::Open(dir / "o.voltree");
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  const Orientation& o = (*s)->meta().orientation;
  EXPECT_EQ(o.sform_code, 4);
  EXPECT_EQ(o.qform_code, 1);
  const std::array<double, 16> want_s = {-0.5, 0, 0, 90, 0, 0.5, 0, -126, 0, 0, 2, -72, 0, 0, 0, 1};
  EXPECT_EQ(o.sform, want_s);
  EXPECT_EQ(o.qform[0], 0.5);
  EXPECT_EQ(o.qform[10], 2.0);
  r = run("info " + q(dir / "o.voltree"));
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("orientation  sform (code 4, mni)"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("[     -0.5         0         0        90 ]"), std::string::npos) << r.out;
  r = run("info " + q(dir / "o.voltree") + " --json");
  ASSERT_EQ(r.rc, 0) << r.out;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["orientation"]["method"], "sform");
  EXPECT_EQ(j["orientation"]["voxel_to_world"][3].get<double>(), 90.0);
  EXPECT_EQ(j["orientation"]["qform_code"], 1);
  // Without a transform: no orientation in the meta, none shown.
  write_text(dir / "p.nii", nifti_file(d, 1, 0, px, ramp(d)));
  r = run("import " + q(dir / "p.nii") + " --block 8 -q -o " + q(dir / "p.voltree"));
  ASSERT_EQ(r.rc, 0) << r.out;
  r = run("info " + q(dir / "p.voltree"));
  EXPECT_EQ(r.out.find("orientation"), std::string::npos) << r.out;
  auto p = Store::Open(dir / "p.voltree");
  ASSERT_TRUE(p.ok());
  EXPECT_FALSE((*p)->meta().orientation.present());
}

TEST(Trust, ABadNiftiSpacingIsReplacedWithAWarning) {
  TempDir dir;
  const Dims3 d{16, 12, 10};
  const float px[3] = {0.5f, 0.0f, std::numeric_limits<float>::quiet_NaN()};
  write_text(dir / "p.nii", nifti_file(d, 1, 0, px, ramp(d)));
  Cmd r = run("import " + q(dir / "p.nii") + " --block 8 -q -o " + q(dir / "p.voltree"));
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_NE(r.out.find("warning: "), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("pixdim[2] is 0"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("pixdim[3] is nan"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("pixdim[1]"), std::string::npos) << r.out;
  auto s = Store::Open(dir / "p.voltree");
  ASSERT_TRUE(s.ok());
  EXPECT_EQ((*s)->meta().spacing.x, 0.5);
  EXPECT_EQ((*s)->meta().spacing.y, 1.0);
  EXPECT_EQ((*s)->meta().spacing.z, 1.0);
  // --spacing given: nothing to warn about.
  r = run("import " + q(dir / "p.nii") + " --block 8 -q --spacing 1x1x1 -o " + q(dir / "q.voltree"));
  ASSERT_EQ(r.rc, 0) << r.out;
  EXPECT_EQ(r.out.find("warning"), std::string::npos) << r.out;
}

}  // namespace
}  // namespace voltree
