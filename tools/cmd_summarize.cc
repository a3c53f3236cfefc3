// voltree summarize: adds the per-node summary (storage/node_summary.h) to a store imported
// before imports wrote it, in place: one pass over the node records, then STORE/summary
// written as summary.partial, synced and renamed (the store's data file is not touched, so a
// viewer or voltreed that has the store open goes on reading it; a crash leaves the store
// as it was, with at most a stale summary.partial that the next run replaces).
// With --tables it also writes STORE/tables (storage/tables_file.h), every node's decoded
// summary tables, which image-metric viewers map instead of decoding them from the store.
#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "cli/cli.h"
#include "storage/errors.h"
#include "storage/lazy_errors.h"
#include "storage/node_summary.h"
#include "storage/store.h"
#include "tools/command.h"
#include "tools/progress.h"

namespace voltree::tools {
namespace {

int run_summarize(int argc, char** argv) {
  CLI::App app{"Add the per-node summary to a store imported before imports wrote it (the file\n"
               "STORE/summary: what a viewer's error model reads instead of every node record).\n"
               "In place and crash-safe: written beside the data file, synced, then renamed in.\n"
               "A store that has a valid summary is left as it is (exit 0) unless --force.\n"
               "--tables also writes STORE/tables: every node's decoded summary tables, which\n"
               "viewers of the image metric map instead of decoding each table from the store\n"
               "(the first image-metric cut sooner, and one copy in memory for all viewers;\n"
               "about 4 bytes a table cell, 2.3 GiB for a 4096^3 volume: docs/BENCHMARKS.md)."};
  std::string path;
  bool json = false, force = false, tables = false, quiet = false;
  int threads = 0;
  app.add_option("STORE", path, "store directory")->required();
  int time_step = -1;
  add_time_option(app, &time_step);
  app.add_flag("--force", force,
               "rewrite the summary even when the store has a valid one (with --tables: the tables file)");
  app.add_flag("--tables", tables, "also write the decoded tables file STORE/tables");
  app.add_option("--threads", threads, "threads that decode the tables (default: the cores, up to 8)")
      ->check(CLI::Range(1, 256));
  app.add_flag("-q,--quiet", quiet, "no progress bar");
  app.add_flag("--json", json, "print one JSON object");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (auto rc = apply_time("summarize", &path, time_step)) return *rc;
  auto opened = Store::Open(path);
  if (!opened.ok()) return fail("summarize", opened.status());
  const Store& s = **opened;
  bool had = false;
  std::string was;
  {
    // Unmapped again before it is replaced.
    auto existing = SummaryMap::Open(path, s.header_checksum(), s.layout().node_count());
    had = existing.ok();
    was = had ? "valid" : existing.status().IsNotFound() ? "none" : existing.status().ToString();
  }
  const auto t0 = std::chrono::steady_clock::now();
  bool written = false;
  int64_t nodes = s.layout().node_count();
  if (!had || (force && !tables)) {
    auto built = BuildSummary(s);
    if (!built.ok()) return fail("summarize", built.status());
    nodes = static_cast<int64_t>(built->entries.size());
    if (Status st = WriteSummaryFile(path, s.header_checksum(), built->exact_ranges, built->entries); !st.ok())
      return fail("summarize", st);
    // Read back as a viewer will: the checksums and the match with the header.
    auto check = SummaryMap::Open(path, s.header_checksum(), s.layout().node_count());
    if (!check.ok()) return fail("summarize", check.status());
    written = true;
  }
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::error_code ec;
  const int64_t bytes =
      static_cast<int64_t>(std::filesystem::file_size(std::filesystem::path(path) / kSummaryFileName, ec));
  // The tables file, when asked for: written unless a valid one is there (or --force).
  bool tables_written = false;
  std::string tables_was = "not asked";
  double tables_secs = 0;
  if (tables) {
    {
      // Valid: this store's, and every chunk passes its check.
      auto existing = TablesMap::Open(path, s.header_checksum(), s.layout().node_count());
      const Status st = existing.ok() ? (*existing)->check_all() : existing.status();
      tables_was = st.ok() ? "valid" : st.IsNotFound() ? "none" : st.ToString();
    }
    if (tables_was != "valid" || force) {
      const auto t1 = std::chrono::steady_clock::now();
      ProgressBar bar(!quiet && !json && stderr_is_tty());
      Status st = LazyErrors::WriteTablesFile(s, threads > 0 ? threads : ErrorModel::PassThreads(),
                                              [&](int64_t done, int64_t total) { bar.update("tables", done, total); });
      bar.finish();
      if (!st.ok()) return fail("summarize", st);
      tables_written = true;
      tables_secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t1).count();
    }
  }
  const int64_t tables_bytes =
      static_cast<int64_t>(std::filesystem::file_size(std::filesystem::path(path) / kTablesFileName, ec));
  if (json) {
    nlohmann::json j{{"store", path}, {"nodes", nodes},     {"summary_bytes", bytes},
                     {"before", was}, {"written", written}, {"seconds", secs}};
    if (tables) {
      j["tables_bytes"] = ec ? 0 : tables_bytes;
      j["tables_before"] = tables_was;
      j["tables_written"] = tables_written;
      j["tables_seconds"] = tables_secs;
    }
    std::printf("%s\n", j.dump().c_str());
    return 0;
  }
  if (written) {
    std::printf("%s: summary of %lld nodes written (%.2f MiB, %.2f s; before: %s)\n", path.c_str(),
                static_cast<long long>(nodes), bytes / 1048576.0, secs, was.c_str());
  } else {
    std::printf("%s: has a valid summary of %lld nodes (%.2f MiB); nothing to do\n", path.c_str(),
                static_cast<long long>(nodes), bytes / 1048576.0);
  }
  if (tables_written) {
    std::printf("%s: tables of %lld nodes written (%.2f MiB, %.2f s; before: %s)\n", path.c_str(),
                static_cast<long long>(nodes), tables_bytes / 1048576.0, tables_secs, tables_was.c_str());
  } else if (tables) {
    std::printf("%s: has a valid tables file (%.2f MiB); nothing to do\n", path.c_str(), tables_bytes / 1048576.0);
  }
  return 0;
}

}  // namespace
VOLTREE_COMMAND("summarize", "add the per-node summary a viewer reads to an older store, in place", run_summarize);
}  // namespace voltree::tools
