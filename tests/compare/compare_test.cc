// `voltree compare` end to end: a synthetic volume made by the built `voltree synth`,
// imported by `voltree import` into a temporary store, compared by `voltree compare`, which
// renders in-process through `voltree render`'s FramePipeline and diffs as `voltree diff`
// (headless GL on llvmpipe).
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <sys/wait.h>
#include <unistd.h>

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

struct RunResult {
  int code = -1;
  std::string out, err;
};

std::string slurp(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

struct TempDir {
  TempDir() {
    char tmpl[] = "/tmp/voltree-compare-XXXXXX";
    const char* p = mkdtemp(tmpl);
    path = p ? p : "/tmp";
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path, ec);
  }
  std::string path;
};

RunResult run_voltree(const std::string& args) {
  TempDir tmp;
  const std::string out = tmp.path + "/out", err = tmp.path + "/err";
  const std::string cmd = std::string(VOLTREE_BIN_DIR) + "/tools/voltree " + args + " >" + out + " 2>" + err;
  const int status = std::system(cmd.c_str());
  RunResult r;
  r.code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  r.out = slurp(out);
  r.err = slurp(err);
  return r;
}

// A 64^3 Marschner-Lobb volume in 16^3 blocks (64 leaves, 3 levels), made once.
const std::string& store() {
  static TempDir dir;
  static std::string path = [] {
    const std::string raw = dir.path + "/ml.raw", st = dir.path + "/ml.voltree";
    auto s = run_voltree("synth marschner-lobb --dims 64x64x64 --type u8 -q -o " + raw);
    EXPECT_EQ(s.code, 0) << s.err;
    auto i = run_voltree("import " + dir.path + "/ml.nhdr --block 16 -q -o " + st);
    EXPECT_EQ(i.code, 0) << i.err;
    return st;
  }();
  return path;
}

const char* kArgs = " --tf mri --view 30,20,1 --size 96x96 --budgets 0,1,8,64";

json results(const std::string& dir) {
  return json::parse(slurp(dir + "/results.json"), nullptr, false);
}

TEST(Compare, WritesEveryFileAndFullResolutionMatchesTheReference) {
  TempDir out;
  auto r = run_voltree("compare " + store() + kArgs + " -o " + out.path);
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.out.find("smallest budget"), std::string::npos) << r.out;
  for (const char* f : {"results.csv", "results.json", "ref.png", "pct_ge_6.png", "blocks_per_level.png",
                        "plots.gp"}) {
    EXPECT_TRUE(fs::exists(out.path + "/" + f)) << f;
    EXPECT_GT(fs::file_size(out.path + "/" + f), 100u) << f;
  }
  json j = results(out.path);
  ASSERT_FALSE(j.is_discarded());
  ASSERT_TRUE(j["rows"].is_array());
  EXPECT_EQ(j["leaves"], 64);
  // The reference: every leaf the transfer function does not hide.
  const int64_t ref_blocks = j["reference"]["blocks"];
  EXPECT_GT(ref_blocks, 1);
  EXPECT_LE(ref_blocks, 64);
  // Every variant at every budget, and its LOD and ΔE images.
  const size_t variants = j["summary"].size();
  ASSERT_GE(variants, 1u);
  EXPECT_EQ(j["rows"].size(), 4 * variants);
  bool coarse_differs = false;
  for (const auto& row : j["rows"]) {
    EXPECT_TRUE(fs::exists(out.path + "/" + row["image"].get<std::string>())) << row.dump();
    EXPECT_TRUE(fs::exists(out.path + "/" + row["diff_image"].get<std::string>())) << row.dump();
    int64_t sum = 0;
    for (const auto& [level, n] : row["blocks_per_level"].items()) sum += n.get<int64_t>();
    EXPECT_EQ(sum, row["blocks"].get<int64_t>()) << row.dump();
    const int64_t budget = row["budget"];
    if (budget == 0 || budget >= 64) {
      // Full resolution: every leaf, the reference image exactly.
      EXPECT_EQ(row["blocks"], ref_blocks) << row.dump();
      EXPECT_EQ(row["pct_ge_6"].get<double>(), 0.0) << row.dump();
      EXPECT_EQ(row["mean_de"].get<double>(), 0.0) << row.dump();
    } else {
      EXPECT_LE(row["blocks"].get<int64_t>(), budget == 1 ? 1 : budget) << row.dump();
      if (budget == 1 && row["pct_ge_6"].get<double>() > 0.0) coarse_differs = true;
    }
  }
  // The root alone (one 16^3 block for a 64^3 volume) must look different from the leaves.
  EXPECT_TRUE(coarse_differs);
  // The CSV has a header and one line per row.
  const std::string csv = slurp(out.path + "/results.csv");
  EXPECT_EQ(csv.rfind("metric,visibility,budget,blocks,pct_ge_6,mean_de", 0), 0u);
  EXPECT_EQ(static_cast<size_t>(std::count(csv.begin(), csv.end(), '\n')), 1 + j["rows"].size());
  // Each variant reaches <= 5% at the latest at full resolution.
  for (const auto& s : j["summary"]) EXPECT_FALSE(s["budget"].is_null()) << s.dump();
}

TEST(Compare, IdenticalAcrossRunsForAFixedView) {
  TempDir a, b;
  const std::string args = " --tf mri --view 120,-30,1.2 --size 96x96 --budgets 1,8 --metrics image,mse --json";
  auto ra = run_voltree("compare " + store() + args + " -o " + a.path);
  ASSERT_EQ(ra.code, 0) << ra.err;
  auto rb = run_voltree("compare " + store() + args + " -o " + b.path);
  ASSERT_EQ(rb.code, 0) << rb.err;
  json ja = json::parse(ra.out, nullptr, false), jb = json::parse(rb.out, nullptr, false);
  ASSERT_FALSE(ja.is_discarded()) << ra.out;
  ASSERT_FALSE(jb.is_discarded()) << rb.out;
  ASSERT_EQ(ja["rows"].size(), jb["rows"].size());
  for (size_t i = 0; i < ja["rows"].size(); ++i) {
    json x = ja["rows"][i], y = jb["rows"][i];
    x.erase("timings");
    y.erase("timings");
    EXPECT_EQ(x, y) << i;
    const std::string img = x["image"];
    EXPECT_EQ(slurp(a.path + "/" + img), slurp(b.path + "/" + img)) << img;
  }
  EXPECT_EQ(slurp(a.path + "/ref.png"), slurp(b.path + "/ref.png"));
  EXPECT_EQ(ja["summary"], jb["summary"]);
}

// --rows names the paper's protocol and the like-for-like set; --metrics adds readings
// (PRESET+FLAG=VALUE) and the oracles, whose cuts fit the budget and, at a budget holding
// every leaf, are the reference.
TEST(Compare, RowSetsReadingsAndTheOracle) {
  TempDir out;
  auto r = run_voltree("compare " + store() + " --tf mri --view 30,20,1 --size 64x64 --budgets 1,8,20,64 "
                       "--rows paper --metrics screen+error=image-de+thickness=opacity,oracle,oracle-greedy -o " +
                       out.path);
  ASSERT_EQ(r.code, 0) << r.err;
  json j = results(out.path);
  ASSERT_FALSE(j.is_discarded());
  std::vector<std::string> labels;
  for (const auto& s : j["summary"]) labels.push_back(s["metric"]);
  EXPECT_EQ(labels, (std::vector<std::string>{"image", "mse-paper", "snrmse-paper",
                                              "screen+error=image-de+thickness=opacity", "oracle",
                                              "oracle-greedy"}));
  const int64_t ref_blocks = j["reference"]["blocks"];
  for (const auto& row : j["rows"]) {
    const std::string m = row["metric"];
    if (m == "mse-paper") {
      EXPECT_EQ(row["reading"], "mse-paper");
      EXPECT_EQ(row["visibility"], "off");  // the paper's baseline: e alone
    }
    if (m == "image") {
      EXPECT_EQ(row["visibility"], "on");
    }
    if (m.rfind("screen+", 0) == 0) {
      EXPECT_EQ(row["reading"], "error=image-de emission=none thickness=opacity area=on visibility=on");
    }
    if (m.rfind("oracle", 0) == 0) {
      EXPECT_EQ(row["reading"], "oracle");
      EXPECT_LE(row["blocks"].get<int64_t>(), row["budget"].get<int64_t>()) << row.dump();
      if (row["budget"] == 64 && m == "oracle-greedy") {
        EXPECT_LE(row["pct_ge_6"].get<double>(), 5.0) << row.dump();  // it stops at --oracle-stop
      } else if (row["budget"] == 64) {
        EXPECT_EQ(row["blocks"], ref_blocks) << row.dump();
        EXPECT_EQ(row["pct_ge_6"].get<double>(), 0.0) << row.dump();
      }
    }
  }
  auto rows = run_voltree("compare " + store() + " --tf mri --budgets 1 --rows most -o " + out.path);
  EXPECT_EQ(rows.code, 2);
  EXPECT_NE(rows.err.find("--rows"), std::string::npos) << rows.err;
  for (const char* bad : {"screen+colour=on", "screen+area", "screen+error=psnr", "best"}) {
    auto b = run_voltree("compare " + store() + " --tf mri --budgets 1 --metrics " + std::string(bad) + " -o " + out.path);
    EXPECT_EQ(b.code, 2) << bad;
  }
}

TEST(Compare, BadInputIsAClearError) {
  TempDir out;
  auto missing = run_voltree("compare /nonexistent/store.voltree --tf mri --budgets 1,2 -o " + out.path);
  EXPECT_EQ(missing.code, 1);
  EXPECT_NE(missing.err.find("voltree compare: "), std::string::npos) << missing.err;
  EXPECT_NE(missing.err.find("/nonexistent/store.voltree"), std::string::npos) << missing.err;
  for (const char* bad : {"1,,2", "a,b", "-5", "1,2,", "12x"}) {
    auto r = run_voltree("compare " + store() + " --tf mri --budgets='" + std::string(bad) + "' -o " + out.path);
    EXPECT_EQ(r.code, 2) << bad << ": " << r.err;
    EXPECT_NE(r.err.find("--budgets"), std::string::npos) << bad << ": " << r.err;
  }
  auto metric = run_voltree("compare " + store() + " --tf mri --budgets 1 --metrics image,psnr -o " + out.path);
  EXPECT_EQ(metric.code, 2);
  EXPECT_NE(metric.err.find("psnr"), std::string::npos) << metric.err;
  auto tf = run_voltree("compare " + store() + " --tf /nonexistent/tf.json --budgets 1 -o " + out.path);
  EXPECT_EQ(tf.code, 1);
  EXPECT_NE(tf.err.find("voltree compare: "), std::string::npos) << tf.err;
  EXPECT_FALSE(fs::exists(out.path + "/results.json"));
}

}  // namespace
