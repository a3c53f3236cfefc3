// The exit codes every command promises (README): 0 success and --help/--version, 1 a
// failure with one line on stderr, 2 a usage error. Table-driven over every sub-command of
// `voltree` and over voltreed; a command missing from the table fails the test.
#include <gtest/gtest.h>

#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <csignal>
#include <filesystem>
#include <regex>
#include <set>
#include <sstream>
#include <thread>

#include "integration/daemon_harness.h"
#include "storage/store.h"

namespace voltree {
namespace {

using namespace testing_daemon;

struct Ran {
  int rc = -1;
  std::string out, err;
};

// Runs `cmd` through the shell with stdout and stderr captured to files in `dir`.
Ran run_captured(const TempDir& dir, const std::string& cmd) {
  const std::string out = dir / "stdout", err = dir / "stderr";
  Ran r;
  r.rc = run(cmd + " > " + out + " 2> " + err + " < /dev/null");
  auto slurp = [](const std::string& p) {
    std::ifstream f(p);
    std::stringstream ss;
    ss << f.rdbuf();
    return ss.str();
  };
  r.out = slurp(out);
  r.err = slurp(err);
  return r;
}

struct Case {
  std::string command;       // sub-command of voltree, or "voltreed"
  std::string missing_file;  // arguments that name a file that is not there (expects 1)
};

// Arguments are complete apart from the missing file, so the failure is the file's.
std::vector<Case> cases(const TempDir& dir) {
  const std::string nope = dir / "no-such-store.voltree";
  const std::string sock = dir / "no-daemon.sock";
  return {
      {"import", dir / "no-such.raw" + " --dims 4x4x4 --type u8 -o " + (dir / "x.voltree")},
      {"info", nope},
      {"hist", nope},
      {"export", nope + " -o " + (dir / "x.raw")},
      {"synth", "rm --dims 8x8x8 -o " + (dir / "no-such-dir/x.raw")},
      {"errors", nope + " --tf ct-bone"},
      {"render", nope + " --tf ct-bone -o " + (dir / "x.png")},
      {"compare", nope + " --tf ct-bone --budgets 1 -o " + (dir / "cmp")},
      {"diff", (dir / "a.png") + " " + (dir / "b.png")},
      {"warm", nope + " --levels 0-1 --socket " + sock},
      {"stat", "--socket " + sock},
      {"verify", nope},
      {"summarize", nope},
      {"view", nope + " --tf ct-bone"},
      {"voltreed", "--socket " + sock + " " + nope},
  };
}

std::string binary_for(const std::string& command) {
  return command == "voltreed" ? voltreed_bin() : voltree_bin() + " " + command;
}

// The sub-commands `voltree help` lists.
std::set<std::string> listed_commands(const TempDir& dir) {
  Ran r = run_captured(dir, voltree_bin() + " help");
  EXPECT_EQ(r.rc, 0);
  std::set<std::string> names;
  std::istringstream in(r.out);
  std::string line;
  bool in_list = false;
  while (std::getline(in, line)) {
    if (line == "commands:") {
      in_list = true;
      continue;
    }
    if (in_list && line.size() > 2 && line[0] == ' ') {
      std::istringstream w(line);
      std::string name;
      w >> name;
      names.insert(name);
    }
  }
  return names;
}

TEST(ExitCodes, EveryCommandIsInTheTable) {
  TempDir dir;
  auto listed = listed_commands(dir);
  ASSERT_FALSE(listed.empty());
  std::set<std::string> tabled;
  for (const auto& c : cases(dir))
    if (c.command != "voltreed") tabled.insert(c.command);
  EXPECT_EQ(listed, tabled);
}

TEST(ExitCodes, BogusFlagIsAUsageError) {
  TempDir dir;
  for (const auto& c : cases(dir)) {
    Ran r = run_captured(dir, binary_for(c.command) + " --no-such-flag");
    EXPECT_EQ(r.rc, 2) << c.command << ": " << r.err;
    EXPECT_NE(r.err.find("--no-such-flag"), std::string::npos) << c.command << ": " << r.err;
    EXPECT_NE(r.err.find("--help"), std::string::npos) << c.command << ": " << r.err;
  }
}

TEST(ExitCodes, MissingRequiredArgumentIsAUsageError) {
  TempDir dir;
  for (const auto& c : cases(dir)) {
    if (c.command == "stat") continue;  // takes no required argument
    Ran r = run_captured(dir, binary_for(c.command));
    EXPECT_EQ(r.rc, 2) << c.command << ": " << r.err;
  }
}

TEST(ExitCodes, MissingFileIsAFailure) {
  TempDir dir;
  for (const auto& c : cases(dir)) {
    Ran r = run_captured(dir, binary_for(c.command) + " " + c.missing_file);
    EXPECT_EQ(r.rc, 1) << c.command << " " << c.missing_file << ": " << r.err;
    EXPECT_FALSE(r.err.empty()) << c.command;
    EXPECT_EQ(r.out, "") << c.command;
  }
}

TEST(ExitCodes, HelpAndVersionSucceed) {
  TempDir dir;
  for (const auto& c : cases(dir)) {
    Ran h = run_captured(dir, binary_for(c.command) + " --help");
    EXPECT_EQ(h.rc, 0) << c.command << ": " << h.err;
    EXPECT_NE(h.out.find("--help"), std::string::npos) << c.command;
    Ran v = run_captured(dir, binary_for(c.command) + " --version");
    EXPECT_EQ(v.rc, 0) << c.command << ": " << v.err;
    EXPECT_NE(v.out.find("0."), std::string::npos) << c.command << ": " << v.out;
  }
  Ran v = run_captured(dir, voltree_bin() + " --version");
  EXPECT_EQ(v.rc, 0);
  EXPECT_EQ(v.out.rfind("voltree ", 0), 0u) << v.out;
  // The store formats it names are the ones this build reads (it said 2-4 while reading 2-6).
  const std::string formats = "(store formats " + std::to_string(kOldestReadableFormatVersion) + "-" +
                              std::to_string(kStoreFormatVersion) + ")";
  EXPECT_NE(v.out.find(formats), std::string::npos) << v.out;
  Ran d = run_captured(dir, voltreed_bin() + " --version");
  EXPECT_NE(d.out.find(formats), std::string::npos) << d.out;
}

TEST(ExitCodes, MalformedSizesAreUsageErrors) {
  TempDir dir;
  const std::string raw = samples_dir() + "/cranium.raw";
  Ran r = run_captured(dir, voltree_bin() + " import " + raw +
                                " --dims 256x256x108 --type i16 --memory 12Q -o " + (dir / "x.voltree"));
  EXPECT_EQ(r.rc, 2) << r.err;
  EXPECT_NE(r.err.find("--memory"), std::string::npos) << r.err;
  r = run_captured(dir, voltreed_bin() + " --mem lots " + (dir / "x.voltree"));
  EXPECT_EQ(r.rc, 2) << r.err;
  EXPECT_NE(r.err.find("--mem"), std::string::npos) << r.err;
  // --mem 0 took the default, 1/8 of RAM (the disk tier's --disk 0 turns it off).
  r = run_captured(dir, voltreed_bin() + " --mem 0 --socket " + (dir / "d.sock") + " " + (dir / "x.voltree"));
  EXPECT_EQ(r.rc, 2) << r.err;
  EXPECT_NE(r.err.find("--mem 0"), std::string::npos) << r.err;
  r = run_captured(dir, voltree_bin() + " render " + (dir / "x.voltree") +
                            " --tf ct-bone --size 0x10 -o " + (dir / "x.png"));
  EXPECT_EQ(r.rc, 2) << r.err;
  EXPECT_NE(r.err.find("--size"), std::string::npos) << r.err;
}

// A malformed value of a flag is a usage error (2, the flag named), as the README says and
// as voltree view already had it: these were failures (1), export --level -5 a success.
TEST(ExitCodes, MalformedValuesAreUsageErrors) {
  TempDir dir;
  const std::string raw = samples_dir() + "/cranium.raw", store = dir / "x.voltree";
  const std::string import = voltree_bin() + " import " + raw + " -o " + store + " ";
  const std::string render = voltree_bin() + " render " + store + " --tf ct-bone -o " + (dir / "x.png") + " ";
  const std::string synth = voltree_bin() + " synth ";
  const std::string compare = voltree_bin() + " compare " + store + " --tf ct-bone --budgets 10 -o " + (dir / "cmp") + " ";
  const std::vector<std::pair<std::string, std::string>> malformed = {
      {import + "--dims abc --type i16", "--dims"},
      {import + "--dims 256x256x108 --type i17", "--type"},
      {import + "--dims 256x256x108 --type i16 --spacing 1x1", "--spacing"},
      {import + "--dims 256x256x108 --type i16 --block 3x", "--block"},
      {import + "--dims 256x256x108 --type i16 --block 1", "--block"},
      {import + "--dims 256x256x108 --type i16 --block 1024", "--block"},
      {import + "--dims 256x256x108 --type i16 --quantize median", "--quantize"},
      {synth + "smoke --dims 8x8x8 -o " + (dir / "s.raw"), "KIND"},
      {synth + "rm --dims 8x8 -o " + (dir / "s.raw"), "--dims"},
      {synth + "rm --dims 8x8x8 --type u9 -o " + (dir / "s.raw"), "--type"},
      {render + "--budget -1", "--budget"},
      {render + "--sampling-rate 0", "--sampling-rate"},
      {render + "--batch -1", "--batch"},
      {render + "--view 30,15,0", "--view"},
      {voltree_bin() + " export " + store + " --level -5 -o " + (dir / "x.raw"), "--level"},
      {compare + "--view 30,15,0", "--view"},
      {compare + "--sampling-rate 0.5", "--sampling-rate"},
      // Each was taken (a wrapped seed, a negative timeout) or failed only after reading.
      {import + "--dims 256x256x108 --type i16 --spacing nanx1x1", "--spacing"},
      {import + "--dims 256x256x108 --type i16 --threshold nan", "--threshold"},
      {import + "--dims 256x256x108 --type i16 --zstd-level 0", "--zstd-level"},
      {import + "--dims 256x256x108 --type i16 --header-bytes -1", "--header-bytes"},
      {synth + "rm --dims 8x8x8 --seed -1 -o " + (dir / "s.raw"), "--seed"},
      {voltree_bin() + " warm " + store + " --timeout -5", "--timeout"},
      {voltree_bin() + " verify " + store + " --max-problems -1", "--max-problems"},
      {render + "--socket ''", "--socket"},
  };
  for (const auto& [cmd, flag] : malformed) {
    Ran r = run_captured(dir, cmd);
    EXPECT_EQ(r.rc, 2) << cmd << ": " << r.err;
    EXPECT_NE(r.err.find(flag), std::string::npos) << cmd << ": " << r.err;
    EXPECT_NE(r.err.find("--help"), std::string::npos) << cmd << ": " << r.err;
  }
  EXPECT_FALSE(std::filesystem::exists(store));
}

// An empty output path (-o '', an unset shell variable) is a usage error at parse; import
// and export did all their work and then failed with "I/O error: : rename failed".
TEST(ExitCodes, AnEmptyOutputPathIsAUsageError) {
  TempDir dir;
  const std::string store = dir / "x.voltree";
  const std::vector<std::string> commands = {" import synth:rm:8x8x8", " synth rm --dims 8x8x8", " export " + store,
                                             " render " + store + " --tf ct-bone", " hist " + store,
                                             " compare " + store + " --tf ct-bone --budgets 1"};
  for (const std::string& cmd : commands) {
    Ran r = run_captured(dir, "cd " + dir.path() + " && " + voltree_bin() + cmd + " -o ''");
    EXPECT_EQ(r.rc, 2) << cmd << ": " << r.err;
    EXPECT_NE(r.err.find("empty path"), std::string::npos) << cmd << ": " << r.err;
  }
}

// A negative --time (or hist --level) is a usage error of one short line; it printed the
// range's upper end, DBL_MAX, in full (309 digits).
TEST(ExitCodes, ANegativeTimeStepIsAShortUsageError) {
  TempDir dir;
  int checked = 0;
  for (const auto& c : cases(dir)) {
    Ran help = run_captured(dir, binary_for(c.command) + " --help");
    if (help.out.find("--time") == std::string::npos) continue;
    Ran r = run_captured(dir, binary_for(c.command) + " " + c.missing_file + " --time -1");
    EXPECT_EQ(r.rc, 2) << c.command << ": " << r.err;
    EXPECT_NE(r.err.find("--time"), std::string::npos) << c.command << ": " << r.err;
    EXPECT_LT(r.err.size(), 200u) << c.command << ": " << r.err;
    ++checked;
  }
  EXPECT_GE(checked, 10);
  Ran r = run_captured(dir, voltree_bin() + " hist " + (dir / "x.voltree") + " --level -1");
  EXPECT_EQ(r.rc, 2) << r.err;
  EXPECT_LT(r.err.size(), 200u) << r.err;
}

// A synth: volume too big for the memory is refused before its generator runs (60000^3 grew
// to 4 GB in 13 s with nothing said: the generator scales itself over whole planes).
TEST(ExitCodes, AnImportTooBigForTheMemoryIsRefusedAtOnce) {
  TempDir dir;
  Ran r = run_captured(dir, voltree_bin() + " import synth:rm:60000x60000x60000 -q -o " + (dir / "huge.voltree"));
  EXPECT_EQ(r.rc, 1) << r.err;
  EXPECT_NE(r.err.find("raise --memory"), std::string::npos) << r.err;
  EXPECT_FALSE(std::filesystem::exists(dir / "huge.voltree"));
  r = run_captured(dir, voltree_bin() + " import synth:rm:64x64x64 --memory 1K -q -o " + (dir / "small.voltree"));
  EXPECT_EQ(r.rc, 1) << r.err;
  EXPECT_NE(r.err.find("(now 1024 bytes)"), std::string::npos) << r.err;
}

// Ctrl-C (SIGINT) or SIGTERM in the middle of an import or a synth leaves no scratch output
// (STORE.partial/, STORE.levels/, OUT.partial: 47-170 MB of them were left), and the
// command still ends by the signal (the shell's 130 or 143).
TEST(Interrupt, AnInterruptedCommandLeavesNoScratchOutput) {
  TempDir dir;
  struct Case {
    std::vector<std::string> args;
    std::string out;
    int sig;
  };
  const std::vector<Case> cases = {
      {{"import", "-q", "--threads", "1", "synth:rm:768x768x768"}, dir / "s.voltree", SIGINT},
      {{"synth", "rm", "--dims", "768x768x768", "--threads", "1", "-q"}, dir / "v.raw", SIGTERM}};
  for (const Case& c : cases) {
    SCOPED_TRACE(c.args[0]);
    const pid_t pid = ::fork();
    if (pid == 0) {
      ::signal(SIGINT, SIG_DFL);  // whatever the test runner left: a background job ignores it
      ::signal(SIGTERM, SIG_DFL);
      std::vector<std::string> a = {voltree_bin()};
      a.insert(a.end(), c.args.begin(), c.args.end());
      a.push_back("-o");
      a.push_back(c.out);
      std::vector<char*> argv;
      for (auto& x : a) argv.push_back(x.data());
      argv.push_back(nullptr);
      ::execv(argv[0], argv.data());
      ::_exit(127);
    }
    ASSERT_GT(pid, 0);
    // Until its scratch output is there (a few hundred ms: a 768^3 volume takes seconds).
    auto scratch = [&] {
      std::vector<std::string> left;
      for (const auto& e : std::filesystem::directory_iterator(dir.path()))
        if (e.path().filename().string().rfind(std::filesystem::path(c.out).filename().string(), 0) == 0)
          left.push_back(e.path().filename().string());
      return left;
    };
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
    while (scratch().empty() && std::chrono::steady_clock::now() < deadline)
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
    ASSERT_FALSE(scratch().empty()) << "no scratch output appeared";
    ::kill(pid, c.sig);
    int st = 0;
    ASSERT_EQ(::waitpid(pid, &st, 0), pid);
    if (WIFEXITED(st) && WEXITSTATUS(st) == 0) {
      GTEST_SKIP() << "the command finished before the signal: nothing to clear";
    }
    EXPECT_TRUE(WIFSIGNALED(st) && WTERMSIG(st) == c.sig) << "status " << st;
    EXPECT_EQ(scratch(), std::vector<std::string>{}) << "left behind";
  }
}

// Thread counts are bounded as voltreed's --workers: -1 was taken as "all cores", and a
// large count allocated a scratch per thread (--threads 100000: 24 GiB, OOM-killed).
TEST(ExitCodes, ThreadCountsOutOfRangeAreUsageErrors) {
  TempDir dir;
  for (const std::string threads : {"-1", "257"}) {
    Ran r = run_captured(dir, voltree_bin() + " import synth:rm:8x8x8 --threads " + threads + " -o " +
                                  (dir / ("t" + threads + ".voltree")));
    EXPECT_EQ(r.rc, 2) << threads << ": " << r.err;
    EXPECT_NE(r.err.find("--threads"), std::string::npos) << r.err;
    r = run_captured(dir, voltree_bin() + " synth rm --dims 8x8x8 --threads " + threads + " -o " +
                              (dir / ("t" + threads + ".raw")));
    EXPECT_EQ(r.rc, 2) << threads << ": " << r.err;
    EXPECT_NE(r.err.find("--threads"), std::string::npos) << r.err;
  }
}

// The range import --help gives for --zstd-level is the one it takes (it said 1..19 and
// took 1..22).
// Usage errors in plain words, not CLI11's: an option given twice, an argument too many,
// a lower bound (the upper one was DBL_MAX in 309 digits).
TEST(Help, UsageErrorsArePlainlySaid) {
  TempDir dir;
  struct Case {
    std::string args, want;
  };
  const std::vector<Case> cases = {
      {"render " + testing_daemon::ct_store(32) + " --size 8x8 --size 9x9 -o " + (dir / "x.png"),
       "--size given 2 times; give it once"},
      {"info a b", "unexpected argument b"},
      {"synth rm --dims 8x8x8 --seed -1 -o " + (dir / "s.raw"), "--seed: -1 is below 0"},
      // PNG is what is written: x.jpg was a PNG under another name.
      {"render " + testing_daemon::ct_store(32) + " --tf ct-bone -o " + (dir / "x.jpg"), "PNG is written; name it .png"}};
  for (const Case& c : cases) {
    Ran r = run_captured(dir, voltree_bin() + " " + c.args);
    EXPECT_EQ(r.rc, 2) << c.args;
    EXPECT_NE(r.err.find(c.want), std::string::npos) << c.args << ": " << r.err;
    EXPECT_LT(r.err.size(), 300u) << r.err;
  }
}

// `voltree help COMMAND` is the command's --help (it printed the list of commands); an
// unknown one is a usage error.
TEST(Help, HelpCommandIsTheCommandsHelp) {
  TempDir dir;
  Ran help = run_captured(dir, voltree_bin() + " help import");
  Ran own = run_captured(dir, voltree_bin() + " import --help");
  EXPECT_EQ(help.rc, 0);
  EXPECT_EQ(help.out, own.out);
  EXPECT_NE(help.out.find("--block"), std::string::npos) << help.out;
  Ran unknown = run_captured(dir, voltree_bin() + " help nosuch");
  EXPECT_EQ(unknown.rc, 2);
  EXPECT_NE(unknown.err.find("unknown command 'nosuch'"), std::string::npos) << unknown.err;
}

TEST(Help, TheZstdLevelRangeIsTheOneImportTakes) {
  TempDir dir;
  Ran help = run_captured(dir, voltree_bin() + " import --help");
  std::smatch m;
  const std::regex range(R"(zstd level for the coefficients \(1\.\.(\d+)\))");
  ASSERT_TRUE(std::regex_search(help.out, m, range)) << help.out;
  const int top = std::stoi(m[1]);
  const std::string import = voltree_bin() + " import synth:rm:8x8x8 -q --zstd-level ";
  Ran r = run_captured(dir, import + std::to_string(top) + " -o " + (dir / "top.voltree"));
  EXPECT_EQ(r.rc, 0) << r.err;
  r = run_captured(dir, import + std::to_string(top + 1) + " -o " + (dir / "over.voltree"));
  EXPECT_NE(r.rc, 0) << "--zstd-level " << top + 1 << " is outside the help's range but was taken";
}

// Every flag the README's command table (and its examples) lists for a command is one that
// the command's --help knows.
TEST(Readme, EveryFlagItListsExists) {
  TempDir dir;
  std::ifstream f(std::string(VOLTREE_SOURCE_DIR) + "/README.md");
  std::stringstream ss;
  ss << f.rdbuf();
  const std::string readme = ss.str();
  const std::regex usage("`(voltreed|voltree-mpi ([a-z]+)|voltree ([a-z]+))( [^`]*)?`");
  const std::regex flag("--[a-z][a-z-]*");
  int checked = 0;
  for (std::sregex_iterator it(readme.begin(), readme.end(), usage), end; it != end; ++it) {
    // voltree-mpi COMMAND --help runs as one MPI rank without mpirun (a singleton).
    const std::string command = (*it)[1].str() == "voltreed" ? "voltreed"
                                : (*it)[2].matched           ? (*it)[2].str()
                                                             : (*it)[3].str();
    const std::string binary = (*it)[2].matched ? std::string(VOLTREE_BIN_DIR) + "/mpi/voltree-mpi " + command
                                                : binary_for(command);
    const std::string text = (*it)[4].str();
    Ran help = run_captured(dir, binary + " --help");
    ASSERT_EQ(help.rc, 0) << "README names `" << (*it)[1] << "`, which has no --help";
    for (std::sregex_iterator g(text.begin(), text.end(), flag); g != end; ++g) {
      EXPECT_NE(help.out.find(g->str()), std::string::npos)
          << "README: `" << (*it)[0] << "`: " << command << " has no " << g->str();
      ++checked;
    }
  }
  EXPECT_GT(checked, 30);
}

// import --tables writes the store's decoded tables file as summarize --tables does: the
// store opens with it mapped (info says so), verify passes, and summarize finds it valid.
TEST(ImportTables, ImportWritesTheTablesFileASummarizeWould) {
  TempDir dir;
  const std::string store = dir / "ct.voltree";
  Ran r = run_captured(dir, voltree_bin() + " import " + samples_dir() +
                                "/cranium.raw --dims 256x256x108 --type i16 --block 16 --tables -q -o " + store);
  ASSERT_EQ(r.rc, 0) << r.err;
  EXPECT_TRUE(std::filesystem::is_regular_file(store + "/tables"));
  EXPECT_FALSE(std::filesystem::exists(store + "/tables.partial"));
  r = run_captured(dir, voltree_bin() + " info --json " + store);
  EXPECT_NE(r.out.find("\"tables_file\":\"ok\""), std::string::npos) << r.out;
  r = run_captured(dir, voltree_bin() + " verify -q " + store);
  EXPECT_EQ(r.rc, 0) << r.err;
  r = run_captured(dir, voltree_bin() + " summarize --tables " + store);
  EXPECT_EQ(r.rc, 0) << r.err;
  EXPECT_NE(r.out.find("has a valid tables file"), std::string::npos) << r.out;
}

}  // namespace
}  // namespace voltree
