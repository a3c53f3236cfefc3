// voltree verify: reads every value of a store, checks every checksum, decodes every node
// and checks the decoded voxels against the node's record. `info` stays cheap (it reads the
// records only); this is the slow, complete check, with a progress bar.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <mutex>
#include <set>
#include <vector>

#include "cli/cli.h"
#include "storage/node_summary.h"
#include "storage/tables_file.h"
#include "storage/reconstruct.h"
#include "storage/series.h"
#include "storage/store.h"
#include "storage/voxel.h"
#include "tools/command.h"
#include "tools/progress.h"

namespace voltree::tools {
namespace {

// The decoded node against its record: every valid voxel within [min, max], the mean of the
// valid voxels equal to the record's (to rounding), a constant node all one value. Values
// that are not finite are outside the summaries by design and are skipped.
template <typename T>
std::string check_voxels(const Layout& L, NodeId n, const NodeRecord& r, const void* block) {
  const Dims3 b = L.block();
  const Dims3 t = L.valid_tile(n).size();
  const T* v = static_cast<const T*>(block);
  double sum = 0, lo = INFINITY, hi = -INFINITY;
  int64_t count = 0;
  for (int64_t z = 0; z < t.z; ++z)
    for (int64_t y = 0; y < t.y; ++y)
      for (int64_t x = 0; x < t.x; ++x) {
        const double d = to_double(v[apron_index(b, x, y, z)]);
        if (!std::isfinite(d)) continue;
        sum += d;
        lo = std::min(lo, d);
        hi = std::max(hi, d);
        ++count;
      }
  if (count == 0) return "";
  if (r.is_constant() && (lo != r.constant || hi != r.constant)) {
    return "constant node decodes to values " + std::to_string(lo) + ".." + std::to_string(hi) +
           ", record says " + std::to_string(r.constant);
  }
  if (lo < r.min || hi > r.max) {
    return "voxels " + std::to_string(lo) + ".." + std::to_string(hi) + " outside the record's range " +
           std::to_string(r.min) + ".." + std::to_string(r.max);
  }
  const double mean = sum / static_cast<double>(count);
  const double tolerance = 1e-6 * std::max(1.0, std::fabs(r.max - r.min)) + 1e-9 * std::fabs(mean);
  if (std::fabs(mean - r.mean) > tolerance) {
    return "mean " + std::to_string(mean) + " differs from the record's " + std::to_string(r.mean);
  }
  return "";
}

struct VerifyFlags {
  bool json = false, quiet = false;
  int max_problems = 20;
};

// One store: its verdict printed (text) or put in *out (--json); 0 when whole, 1 when not.
int verify_store(const std::string& path, const VerifyFlags& flags, nlohmann::json* out) {
  const bool json = flags.json, quiet = flags.quiet;
  const int max_problems = flags.max_problems;
  auto opened = Store::Open(path);
  if (!opened.ok()) {
    // A script asked for JSON: a store that does not open is a verdict too (ok: false).
    if (json) *out = nlohmann::json{{"store", path}, {"ok", false}, {"opened", false}, {"error", opened.status().ToString()}};
    return fail("verify", opened.status());
  }
  const Store& s = **opened;
  const Layout& L = s.layout();
  const DataType dtype = s.meta().dtype;

  std::vector<std::string> problems;
  int64_t problem_count = 0;
  auto problem = [&](NodeId n, const std::string& what) {
    ++problem_count;
    if (static_cast<int>(problems.size()) < max_problems) problems.push_back(n.ToString() + ": " + what);
  };

  // The records as stored, in key order: the count, and no key that is not a node.
  int64_t records = 0;
  Status walk = s.for_each_node([&](NodeId n, const NodeRecord&) {
    if (!L.exists(n)) problem(n, "a record for a node the layout does not have");
    ++records;
    return Status::Ok();
  });
  if (!walk.ok()) problem(L.root(), "walking the node records: " + walk.ToString());
  if (records != s.meta().nodes) {
    problem(L.root(), std::to_string(records) + " node records, the header says " +
                          std::to_string(s.meta().nodes));
  }

  // The per-node summary, where the store has one: its checksums, and its entries equal to
  // what the record pass builds (a summary that differs would change a viewer's cuts).
  std::string summary = "none";
  {
    auto map = SummaryMap::Open(path, s.header_checksum(), L.node_count());
    if (map.status().IsUnsupported()) {
      // An older version of the derived file: not damage. A viewer reads the records instead.
      summary = "outdated";
    } else if (!map.ok() && !map.status().IsNotFound()) {
      problem(L.root(), "summary: " + map.status().ToString() + " (voltree summarize rewrites it)");
      summary = "damaged";
    } else if (map.ok()) {
      auto built = BuildSummary(s);
      const SummaryMap& m = **map;
      int64_t differ = 0;
      if (built.ok() && static_cast<int64_t>(built->entries.size()) == m.size()) {
        for (int64_t i = 0; i < m.size(); ++i)
          differ += std::memcmp(&built->entries[i], &m.entries()[i], sizeof(SummaryEntry)) != 0;
      }
      if (!built.ok()) {
        problem(L.root(), "summary: the records it is built from: " + built.status().ToString());
        summary = "damaged";
      } else if (differ > 0 || built->exact_ranges != m.exact_ranges()) {
        problem(L.root(), "summary: " + std::to_string(differ) + " entries differ from the node records" +
                              " (voltree summarize --force rewrites it)");
        summary = "damaged";
      } else {
        summary = "ok";
      }
    }
  }

  // The decoded tables file (summarize --tables), where there is one: every chunk's checksum.
  std::string tables_file = "none";
  {
    auto map = TablesMap::Open(path, s.header_checksum(), L.node_count());
    Status st = map.ok() ? (*map)->check_all() : map.status();
    if (map.status().IsUnsupported()) {
      tables_file = "outdated";
    } else if (!st.ok() && !st.IsNotFound()) {
      problem(L.root(), "tables file: " + st.ToString() + " (voltree summarize --tables --force rewrites it)");
      tables_file = "damaged";
    } else if (map.ok()) {
      tables_file = "ok";
    }
  }

  // Every node: record, coefficients, histogram, correspondence, then the decode. Level by
  // level, so that the reconstructor's cache holds each node's parent when it is decoded.
  Reconstructor rec(s);
  // What a damaged node costs the rest: its descendants are lost (rebuilt from it), its
  // neighbours are served with a clamped apron (reconstruct.h).
  std::mutex clamped_mu;
  std::set<uint64_t> clamped;
  rec.set_damage_listener([&](NodeId block, NodeId) {
    std::lock_guard<std::mutex> l(clamped_mu);
    clamped.insert(block.raw());
  });
  std::vector<std::string> lost;
  int64_t lost_count = 0;
  std::vector<uint8_t> block(rec.block_bytes());
  ProgressBar bar(!quiet && stderr_is_tty());
  int64_t done = 0, decoded = 0, bytes_read = 0;
  const int64_t total = s.meta().nodes;
  for (int l = 0; l < L.levels(); ++l) {
    for (NodeId n : L.level_nodes(l)) {
      bar.update("verify", ++done, total);
      auto r = s.node(n);
      if (!r.ok()) {
        problem(n, "record: " + r.status().ToString());
        continue;
      }
      if (!r->is_constant()) {
        Status c = s.read_coefficients(n, [&](std::string_view bytes) {
          bytes_read += static_cast<int64_t>(bytes.size());
          return Status::Ok();
        });
        if (!c.ok()) problem(n, "coefficients: " + c.ToString());
      }
      if (auto h = s.histogram(n); !h.ok()) problem(n, "histogram: " + h.status().ToString());
      if (l > 0) {
        if (auto t = s.correspondence(n); !t.ok()) problem(n, "correspondence: " + t.status().ToString());
      }
      Status d = rec.reconstruct(n, block.data());
      if (!d.ok()) {
        problem(n, "decode: " + d.ToString());
        if (static_cast<int>(lost.size()) < max_problems) lost.push_back(n.ToString());
        ++lost_count;
        continue;
      }
      ++decoded;
      std::string bad = dispatch_dtype(dtype, [&](auto t) {
        return check_voxels<decltype(t)>(L, n, *r, block.data());
      });
      if (!bad.empty()) problem(n, bad);
    }
  }
  bar.finish();

  std::vector<std::string> clamped_names;
  for (uint64_t raw : clamped) {
    if (static_cast<int>(clamped_names.size()) < max_problems) clamped_names.push_back(NodeId(raw).ToString());
  }
  if (json) {
    nlohmann::json j{{"store", path},        {"ok", problem_count == 0}, {"nodes", total},
                     {"records", records},   {"decoded", decoded},       {"coefficient_bytes", bytes_read},
                     {"summary", summary},
                     {"tables_file", tables_file},
                     {"problems", problems}, {"problem_count", problem_count},
                     {"lost_nodes", lost_count}, {"lost", lost},
                     {"clamped_apron_nodes", clamped.size()}, {"clamped_apron", clamped_names}};
    *out = std::move(j);
  } else if (problem_count == 0) {
    std::printf("%s: OK (%lld nodes decoded, %.2f MiB of coefficients, every checksum verified)\n",
                path.c_str(), static_cast<long long>(decoded), bytes_read / 1048576.0);
    if (summary == "outdated")
      std::printf("%s: its summary file is an older version, not read by this build (a viewer reads every node "
                  "record when it opens): voltree summarize rewrites it\n",
                  path.c_str());
  } else {
    for (const auto& p : problems) std::fprintf(stderr, "voltree verify: %s\n", p.c_str());
    if (problem_count > static_cast<int64_t>(problems.size())) {
      std::fprintf(stderr, "voltree verify: ... and %lld more\n",
                   static_cast<long long>(problem_count - static_cast<int64_t>(problems.size())));
    }
    std::fprintf(stderr, "voltree verify: %s is damaged: %lld problems in %lld nodes\n", path.c_str(),
                 static_cast<long long>(problem_count), static_cast<long long>(total));
    std::fprintf(stderr,
                 "voltree verify: what a viewer loses: %lld nodes cannot be rebuilt (damaged, or under a damaged "
                 "ancestor); %zu more are served with the apron towards a damaged neighbour clamped; the other %lld "
                 "are whole\n",
                 static_cast<long long>(lost_count), clamped.size(),
                 static_cast<long long>(total - lost_count - static_cast<int64_t>(clamped.size())));
  }
  return problem_count == 0 ? 0 : 1;
}

int run_verify(int argc, char** argv) {
  CLI::App app{"Check a whole store: every value read and its checksum verified, every node\n"
               "decoded and compared with its record. Exit 0 when the store is whole, 1 when not.\n"
               "A time series is checked step by step, unless --time names one."};
  std::string path;
  VerifyFlags flags;
  app.add_option("STORE", path, "store directory, or a time series' folder")->required();
  int time_step = -1;
  add_time_option(app, &time_step);
  app.add_option("--max-problems", flags.max_problems, "problems listed before the rest are only counted")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  app.add_flag("--json", flags.json, "print one JSON object");
  app.add_flag("-q,--quiet", flags.quiet, "no progress bar");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  auto print = [](const nlohmann::json& j) {
    std::printf("%s\n", j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace).c_str());
  };
  if (time_step < 0 && is_series(path)) {
    // Every step (it said "give --time 0..N-1"): one verdict for the series.
    auto series = open_series(path);
    if (!series.ok()) {
      if (flags.json)
        print(nlohmann::json{{"store", path}, {"ok", false}, {"opened", false}, {"error", series.status().ToString()}});
      return fail("verify", series.status());
    }
    nlohmann::json steps = nlohmann::json::array();
    int rc = 0, damaged = 0;
    for (const std::string& step : series->steps) {
      nlohmann::json j;
      const int step_rc = verify_store(step, flags, &j);
      rc = std::max(rc, step_rc);
      damaged += step_rc != 0;
      if (flags.json) steps.push_back(std::move(j));
    }
    if (flags.json) {
      print(nlohmann::json{{"series", path},
                           {"ok", rc == 0},
                           {"step_count", series->steps.size()},
                           {"damaged_steps", damaged},
                           {"steps", std::move(steps)}});
    } else if (rc == 0) {
      std::printf("%s: OK (all %zu steps)\n", path.c_str(), series->steps.size());
    } else {
      std::fprintf(stderr, "voltree verify: %s: %d of %zu steps damaged\n", path.c_str(), damaged,
                   series->steps.size());
    }
    return rc;
  }
  if (auto rc = apply_time("verify", &path, time_step)) return *rc;
  nlohmann::json j;
  const int rc = verify_store(path, flags, &j);
  if (flags.json) print(j);
  return rc;
}

}  // namespace
VOLTREE_COMMAND("verify", "check every checksum and decode every node of a store", run_verify);
}  // namespace voltree::tools
