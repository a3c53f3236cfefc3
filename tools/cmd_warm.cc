// voltree warm: prefills the running daemon's cache with whole levels of a store, or with
// recorded cuts, so that the first views of a session are served from memory.
//
// --cuts FILE: one cut per line, node ids separated by spaces or commas, each written as
// NodeId::ToString prints it ("L2(3,1,0)") or as the raw 64-bit id in decimal; '#' starts
// a comment; an id repeated within a cut is acquired once (a cut holds each block once).
// Blocks are acquired in batches (at most this connection's fair share of the daemon's
// cache: daemon/README.md, "Capacity"), waited for, and released, so they count as visits
// and stay in the LFU order of a real session.
#include <CLI/CLI.hpp>
#include <charconv>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>
#include <sstream>
#include <string_view>
#include <unordered_set>

#include "cli/cli.h"
#include "client/client.h"
#include "client/protocol.h"
#include "storage/layout.h"
#include "tools/command.h"
#include "tools/progress.h"

namespace voltree::tools {
namespace {

// A whole decimal number that fits `T` (no sign, no overflow).
template <typename T>
bool decimal(std::string_view text, T* out) {
  if (text.empty()) return false;
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), *out);
  return ec == std::errc() && end == text.data() + text.size();
}

bool parse_node(const std::string& tok, NodeId* out) {
  static const std::regex kNode(R"(L(\d+)\((\d+),(\d+),(\d+)\))");
  std::smatch m;
  if (std::regex_match(tok, m, kNode)) {
    int level = 0;
    int64_t x = 0, y = 0, z = 0;
    if (!decimal(m.str(1), &level) || !decimal(m.str(2), &x) || !decimal(m.str(3), &y) || !decimal(m.str(4), &z))
      return false;  // too many digits for any node
    const int64_t lim = int64_t{1} << NodeId::kBitsPerAxis;
    if (level >= NodeId::kMaxLevels || x >= lim || y >= lim || z >= lim) return false;
    *out = NodeId::Make(level, x, y, z);
    return true;
  }
  uint64_t raw = 0;
  if (tok.find_first_not_of("0123456789") == std::string::npos && decimal(tok, &raw)) {
    *out = NodeId(raw);
    return true;
  }
  return false;
}

// The cuts of `path`; *repeated counts the ids dropped as repeats within their cut.
Status read_cuts(const std::string& path, const Layout& layout,
                 std::vector<std::vector<NodeId>>* cuts, int64_t* repeated) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec))
    return Status::InvalidArgument("--cuts " + path + " is a directory, not a file of cuts");
  std::ifstream f(path);
  if (!f) return Status::NotFound("cannot read " + path);
  std::string line;
  for (int lineno = 1; std::getline(f, line); ++lineno) {
    if (auto h = line.find('#'); h != std::string::npos) line.resize(h);
    // Separators: white space, and commas outside an id's parentheses.
    int depth = 0;
    for (auto& ch : line) {
      if (ch == '(') ++depth;
      if (ch == ')') --depth;
      if (ch == ',' && depth == 0) ch = ' ';
    }
    std::istringstream in(line);
    std::vector<NodeId> cut;
    std::unordered_set<uint64_t> seen;
    for (std::string tok; in >> tok;) {
      NodeId n;
      if (!parse_node(tok, &n) || !layout.exists(n)) {
        return Status::InvalidArgument(path + ":" + std::to_string(lineno) + ": '" + tok +
                                       "' is not a node of this store");
      }
      if (seen.insert(n.raw()).second) {
        cut.push_back(n);
      } else {
        ++*repeated;
      }
    }
    if (!cut.empty()) cuts->push_back(std::move(cut));
  }
  return Status::Ok();
}

int run_warm(int argc, char** argv) {
  CLI::App app{"Prefill the running voltreed's cache with levels of STORE or recorded cuts."};
  app.name(argv[0]);
  std::string store, socket, levels, cuts_file;
  bool json = false, quiet = false;
  int timeout_s = 600;
  app.add_option("STORE", store, "a store the daemon serves")->required();
  int time_step = -1;
  add_time_option(app, &time_step);
  auto* lv = app.add_option("--levels", levels,
                            "levels A-B (or one level A), root = 0 (default: from the root down "
                            "as far as one share of the daemon's RAM tier holds)");
  app.add_option("--cuts", cuts_file, "a file of recorded cuts, one per line")->excludes(lv);
  app.add_option("--socket", socket, std::string("the daemon's socket (default ") + client::wire::kDefaultSocketHelp + ")")
      ->check(cli::NonEmptyPath());
  app.add_option("--timeout", timeout_s, "seconds to wait for one batch (default 600)")->check(CLI::Range(1, 86400));
  app.add_flag("--json", json, "print one JSON object");
  app.add_flag("-q,--quiet", quiet, "no progress bar");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (auto rc = apply_time("warm", &store, time_step)) return *rc;

  auto cr = client::Client::Connect(socket, std::chrono::milliseconds(3000));
  if (!cr.ok()) return fail("warm", cr.status());
  client::Client& c = **cr;
  auto info = c.open(store);
  if (!info.ok()) return fail("warm", info.status());
  const Layout layout(info->dims, info->block);
  // Batches of this connection's share of the daemon's cache (each released before the
  // next; SegmentView::batch_blocks leaves room for the parents their rebuilds pin).
  const uint32_t batch_max =
      std::min<uint32_t>(client::wire::kMaxCutBlocks, c.segment().batch_blocks(info->block_bytes));

  std::vector<std::vector<NodeId>> cuts;
  int64_t repeated = 0;
  if (!cuts_file.empty()) {
    Status s = read_cuts(cuts_file, layout, &cuts, &repeated);
    if (!s.ok()) return fail("warm", s);
    if (cuts.empty()) return fail("warm", Status::InvalidArgument("--cuts " + cuts_file + " holds no node ids"));
    if (repeated > 0) {
      std::fprintf(stderr, "voltree warm: %s: %lld repeated id%s within a cut, acquired once\n",
                   cuts_file.c_str(), static_cast<long long>(repeated), repeated == 1 ? "" : "s");
    }
  } else {
    int a = 0, b = -1;
    if (!levels.empty()) {
      int n = std::sscanf(levels.c_str(), "%d-%d", &a, &b);
      if (n == 1) b = a;
      if (n < 1 || a < 0 || b < a) {
        std::fprintf(stderr, "voltree warm: --levels '%s': want A-B within 0-%d\n",
                     levels.c_str(), layout.levels() - 1);
        return 2;
      }
      // Well formed but past this store's levels: a failure (1), as export's and hist's --level.
      if (b >= layout.levels()) {
        return fail("warm", Status::InvalidArgument("--levels '" + levels + "': the store has levels 0-" +
                                                    std::to_string(layout.levels() - 1)));
      }
    } else {
      int64_t total = 0;
      for (int l = 0; l < layout.levels(); ++l) {
        total += layout.grid(l).count();
        if (total > batch_max && l > 0) break;
        b = l;
      }
    }
    for (int l = a; l <= b; ++l) cuts.push_back(layout.level_nodes(l));
  }
  int64_t total = 0;
  for (const auto& cut : cuts) total += static_cast<int64_t>(cut.size());

  ProgressBar bar(!quiet && !json && stderr_is_tty());
  auto before = c.stats();
  const auto t0 = std::chrono::steady_clock::now();
  int64_t done = 0, resident = 0, failed = 0;
  std::vector<client::wire::CutEntry> entries;
  std::vector<client::wire::ReadyEntry> ready;
  for (const auto& cut : cuts) {
    for (size_t at = 0; at < cut.size(); at += batch_max) {
      const size_t n = std::min<size_t>(batch_max, cut.size() - at);
      entries.resize(n);
      for (size_t i = 0; i < n; ++i) {
        entries[i] = {cut[at + i].raw(), 1.0f - static_cast<float>(i) / static_cast<float>(n)};
      }
      auto a = c.acquire(info->id, entries.data(), static_cast<uint32_t>(n));
      if (!a.ok()) return fail("warm", a.status());
      resident += static_cast<int64_t>(a->ready.size());
      done += static_cast<int64_t>(a->ready.size());
      uint32_t pending = a->pending;
      const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(timeout_s);
      while (pending > 0) {
        if (std::chrono::steady_clock::now() > deadline) {
          return fail("warm", Status::Unavailable(std::to_string(pending) +
                                                  " blocks not ready within --timeout"));
        }
        ready.clear();
        Status s = c.take_ready(a->lease, &ready, std::chrono::milliseconds(100));
        if (!s.ok()) return fail("warm", s);
        for (const auto& e : ready) {
          --pending;
          ++done;
          if (e.status != 0) ++failed;
        }
        bar.update("warm", done, total);
      }
      bar.update("warm", done, total);
      Status s = c.release(a->lease);
      if (!s.ok()) return fail("warm", s);
    }
  }
  bar.finish();
  const double secs =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  auto after = c.stats();
  auto counter = [](const auto& st, const char* name) -> uint64_t {
    if (!st.ok()) return 0;
    for (const auto& [k, v] : *st) {
      if (k == name) return v;
    }
    return 0;
  };
  const uint64_t rebuilt = counter(after, "misses") - counter(before, "misses");
  const uint64_t from_disk = counter(after, "disk_hits") - counter(before, "disk_hits");
  if (json) {
    nlohmann::json j{{"store", store},
                     {"cuts", cuts.size()},
                     {"blocks", total},
                     {"repeated_ids", repeated},
                     {"already_resident", resident},
                     {"rebuilt", rebuilt},
                     {"from_disk", from_disk},
                     {"failed", failed},
                     {"seconds", secs},
                     {"resident_blocks", counter(after, "resident_blocks")}};
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf("warmed %lld blocks of %s in %.2fs: %lld already resident, %llu rebuilt, %llu "
                "from disk%s\n",
                static_cast<long long>(total), store.c_str(), secs,
                static_cast<long long>(resident), static_cast<unsigned long long>(rebuilt),
                static_cast<unsigned long long>(from_disk),
                failed ? (", " + std::to_string(failed) + " failed").c_str() : "");
  }
  if (failed) {
    return fail("warm", Status::Corruption(std::to_string(failed) +
                                           " blocks could not be rebuilt (see voltreed's log)"));
  }
  return 0;
}

}  // namespace
VOLTREE_COMMAND("warm", "prefill the daemon's cache with levels or recorded cuts", run_warm);
}  // namespace voltree::tools
