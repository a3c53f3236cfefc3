// voltree-mpi import against voltree import: the same input gives the same store, byte for
// byte (data.mdb), on 1, 2 and 4 ranks, for the CT (i16, 32³ blocks) and synthetic volumes
// of odd sizes in other types, blocks and quantisers; a rank killed mid-import leaves no
// store, and the same command run again redoes only the unfinished tasks and gives the same
// store.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "mpi_test_util.h"

namespace voltree::mpi {
namespace {

namespace fs = std::filesystem;
using render::testing::run_voltree;
using render::testing::TempDir;
using testing::run_mpi;

std::string slurp(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

// The stores' data files are the same bytes (a different meta, node or pack would differ),
// and so are their summary files.
void expect_same_store(const std::string& a, const std::string& b) {
  const std::string da = slurp(a + "/data.mdb"), db = slurp(b + "/data.mdb");
  ASSERT_FALSE(da.empty()) << a;
  EXPECT_TRUE(da == db) << a << " and " << b << " differ (" << da.size() << " and " << db.size() << " bytes)";
  // And the per-node summary beside it (storage/node_summary.h), written by both.
  const std::string sa = slurp(a + "/summary"), sb = slurp(b + "/summary");
  ASSERT_FALSE(sa.empty()) << a << ": no summary";
  EXPECT_TRUE(sa == sb) << a << " and " << b << ": the summaries differ";
}

const std::string kCt = std::string(VOLTREE_SOURCE_DIR) + "/data/samples/cranium.raw";

struct Input {
  std::string name, args;
};
std::vector<Input> inputs() {
  return {
      {"ct", kCt + " --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5"},
      {"rm-u16-histogram", "synth:rm:75x61x47 --type u16 --quantize histogram --block 16"},
      {"noise-f32", "synth:noise:50x37x29 --type f32 --block 8x8x16"},
      {"ml-u8", "synth:marschner-lobb:41x40x39 --block 8 --seed 3"},
  };
}

class ImportMpi : public ::testing::TestWithParam<int> {};

TEST_P(ImportMpi, EqualsVoltreeImport) {
  const int ranks = GetParam();
  TempDir dir;
  for (const Input& in : inputs()) {
    SCOPED_TRACE(in.name);
    const std::string one = dir.path + "/" + in.name + ".voltree", many = dir.path + "/" + in.name + "-mpi.voltree";
    auto r1 = run_voltree("import " + in.args + " -o " + one + " -q");
    ASSERT_EQ(r1.code, 0) << r1.err;
    auto rn = run_mpi(ranks, "import " + in.args + " -o " + many + " --json");
    ASSERT_EQ(rn.code, 0) << rn.err;
    const auto j = nlohmann::json::parse(rn.out);
    EXPECT_EQ(j["ranks"], ranks);
    // At least 4 tasks per rank, unless the tree is too shallow (subtrees one level up
    // from the leaves at the most).
    if (j["split_level"].get<int>() < j["levels"].get<int>() - 2) {
      EXPECT_GE(j["subtrees"].get<int>(), 4 * ranks);
    }
    EXPECT_EQ(j["subtrees_done_before"], 0);
    expect_same_store(one, many);
    EXPECT_FALSE(fs::exists(many + ".mpi")) << "the scratch folder is removed";
    auto v = run_voltree("verify " + many);
    EXPECT_EQ(v.code, 0) << v.out << v.err;
  }
}

INSTANTIATE_TEST_SUITE_P(Ranks, ImportMpi, ::testing::Values(1, 2, 4),
                         [](const auto& info) { return "np" + std::to_string(info.param); });

int count_shards(const std::string& scratch) {
  int n = 0;
  for (const auto& e : fs::directory_iterator(scratch)) {
    const std::string name = e.path().filename().string();
    n += name.rfind("shard-", 0) == 0 && name.find(".partial") == std::string::npos;
  }
  return n;
}

// One rank, killed after exactly 3 subtrees: 3 shards and no store; run again (on two
// ranks, the same tasks), it redoes only the other subtrees, and the store is import's.
TEST(ImportMpiRestart, AKilledRunIsFinishedByTheNextRun) {
  TempDir dir;
  const std::string args = "synth:rm:120x100x90 --type u16 --block 16", tasks = " --min-tasks 16";
  const std::string ref = dir.path + "/ref.voltree", out = dir.path + "/out.voltree";
  auto r = run_voltree("import " + args + " -o " + ref + " -q");
  ASSERT_EQ(r.code, 0) << r.err;
  auto killed = run_mpi(1, "import " + args + tasks + " -o " + out, "VOLTREE_MPI_KILL_AFTER=0:3");
  EXPECT_NE(killed.code, 0);
  EXPECT_FALSE(fs::exists(out));
  ASSERT_TRUE(fs::exists(out + ".mpi"));
  EXPECT_EQ(count_shards(out + ".mpi"), 3);
  auto again = run_mpi(2, "import " + args + tasks + " -o " + out + " --json");
  ASSERT_EQ(again.code, 0) << again.err;
  const auto j = nlohmann::json::parse(again.out);
  EXPECT_EQ(j["subtrees_done_before"], 3);
  EXPECT_EQ(j["slabs_done_before"], j["slabs"]);  // the staging had finished
  EXPECT_GT(j["subtrees"].get<int>(), 3);
  expect_same_store(ref, out);
  EXPECT_FALSE(fs::exists(out + ".mpi"));
}

// Four ranks, one killed after its first subtree (the others are stopped by mpirun
// wherever they are, a shard half written among them): the next run finishes the store.
TEST(ImportMpiRestart, ARankKilledAmongFourThenARestart) {
  TempDir dir;
  const std::string args = "synth:noise:96x80x72 --type i16 --block 8", tasks = " --min-tasks 64";
  const std::string ref = dir.path + "/ref.voltree", out = dir.path + "/out.voltree";
  auto r = run_voltree("import " + args + " -o " + ref + " -q");
  ASSERT_EQ(r.code, 0) << r.err;
  auto killed = run_mpi(4, "import " + args + tasks + " -o " + out, "VOLTREE_MPI_KILL_AFTER=2:1");
  EXPECT_NE(killed.code, 0);
  EXPECT_FALSE(fs::exists(out));
  auto again = run_mpi(4, "import " + args + tasks + " -o " + out + " --json");
  ASSERT_EQ(again.code, 0) << again.err;
  const auto j = nlohmann::json::parse(again.out);
  EXPECT_GE(j["subtrees_done_before"].get<int>(), 1);
  expect_same_store(ref, out);
}

// Without --min-tasks the tasks follow the rank count (4 per rank); a restart on another
// number of ranks keeps the first run's tasks and finishes them.
TEST(ImportMpiRestart, ARestartOnOtherRanksKeepsTheFirstRunsTasks) {
  TempDir dir;
  const std::string args = "synth:ml:130x120x110 --type u16 --block 16";
  const std::string ref = dir.path + "/ref.voltree", out = dir.path + "/out.voltree";
  auto r = run_voltree("import " + args + " -o " + ref + " -q");
  ASSERT_EQ(r.code, 0) << r.err;
  auto killed = run_mpi(1, "import " + args + " -o " + out, "VOLTREE_MPI_KILL_AFTER=0:2");
  EXPECT_NE(killed.code, 0);
  auto again = run_mpi(4, "import " + args + " -o " + out + " --json");
  ASSERT_EQ(again.code, 0) << again.err;
  const auto j = nlohmann::json::parse(again.out);
  EXPECT_EQ(j["subtrees_done_before"], 2);
  EXPECT_LT(j["subtrees"].get<int>(), 16);  // one rank's tasks (4 at least), not four ranks' (16)
  expect_same_store(ref, out);
}

TEST(ImportMpiCli, RefusesWhatItMustNotOverwrite) {
  TempDir dir;
  const std::string out = dir.path + "/x.voltree";
  auto r = run_mpi(2, "import synth:rm:40x40x40 -o " + out);
  ASSERT_EQ(r.code, 0) << r.err;
  r = run_mpi(2, "import synth:rm:40x40x40 -o " + out);  // exists, no --force
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("exists"), std::string::npos) << r.err;
  r = run_mpi(2, "import synth:rm:40x40x40 --force -o " + out);
  EXPECT_EQ(r.code, 0) << r.err;
  // A scratch folder of another import is not taken over.
  fs::create_directories(dir.path + "/y.voltree.mpi");
  std::ofstream(dir.path + "/y.voltree.mpi/plan.json") << "{\"input\": \"something else\"}";
  r = run_mpi(2, "import synth:rm:40x40x40 -o " + dir.path + "/y.voltree");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("another import"), std::string::npos) << r.err;
  r = run_mpi(2, "import synth:rm:40x40x40 --block 7 -o " + dir.path + "/z.voltree");
  EXPECT_EQ(r.code, 1) << r.err;
}

}  // namespace
}  // namespace voltree::mpi
