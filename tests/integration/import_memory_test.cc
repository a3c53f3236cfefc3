// The import's RSS (issue 16 item 5): what it reads back of the store it writes (records,
// and every value when it packs format 5) goes through LMDB's read-only map, whose pages
// used to stay mapped (2.9 GiB of a 2048³ u16 import). StoreWriter drops them as it goes
// (storage/store.cc, drop_map_pages). A real `voltree import` process, its maps sampled.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <string>

#include "integration/daemon_harness.h"

namespace voltree {
namespace {

using namespace testing_daemon;

// The resident kB of pid's mappings of files whose path contains `part`, summed (smaps).
int64_t mapped_kb(pid_t pid, const std::string& part) {
  std::FILE* f = std::fopen(("/proc/" + std::to_string(pid) + "/smaps").c_str(), "re");
  if (!f) return -1;
  int64_t kb = 0;
  bool ours = false;
  char line[4096];
  while (std::fgets(line, sizeof line, f)) {
    unsigned long lo, hi;
    if (std::sscanf(line, "%lx-%lx ", &lo, &hi) == 2) {  // a mapping's header line
      ours = std::strstr(line, part.c_str()) != nullptr;
      continue;
    }
    long long rss;
    if (ours && std::sscanf(line, "Rss: %lld kB", &rss) == 1) kb += rss;
  }
  std::fclose(f);
  return kb;
}

TEST(ImportMemory, TheMapOfTheStoreBeingWrittenKeepsFewPages) {
  TempDir dir;
  const std::string out = dir / "s.voltree";
  const pid_t pid = ::fork();
  if (pid == 0) {
    const std::string bin = voltree_bin();
    ::execl(bin.c_str(), bin.c_str(), "import", "synth:rm:512x512x512", "--type", "u16", "-q", "-o",
            out.c_str(), static_cast<char*>(nullptr));
    ::_exit(127);
  }
  ASSERT_GT(pid, 0);
  // Sampled until it exits: the packing reads the whole scratch file (~54 MB here) in one
  // pass, so without the drops the map's pages only grow until the file is closed.
  int64_t peak = 0;
  int status = 0;
  for (;;) {
    const pid_t r = ::waitpid(pid, &status, WNOHANG);
    if (r == pid) break;
    ASSERT_EQ(r, 0);
    peak = std::max(peak, mapped_kb(pid, "s.voltree.partial"));
    ::usleep(2000);
  }
  ASSERT_TRUE(WIFEXITED(status));
  ASSERT_EQ(WEXITSTATUS(status), 0);
  const uintmax_t bytes = std::filesystem::file_size(out + "/data.mdb");
  ASSERT_GT(bytes, uintmax_t{40} << 20);
  // The drops come every 256 reads (16 MiB of fault-around) and every 16 MiB of values read.
  EXPECT_LT(peak, 28 << 10) << "KiB of the store's map resident at once, of a " << (bytes >> 20)
                            << " MiB store";
  EXPECT_GT(peak, 0) << "the sampling saw the map";
}

}  // namespace
}  // namespace voltree
