// Correspondence-table decode throughput: every table of each store decoded N times by
// corr_table_decode, after checking that it returns the store's entries. To compare two
// decoders, run two builds' binaries on the same stores back to back (docs/BENCHMARKS.md:
// the 1.2x of 2026-12-24 was measured with the old decoder copied into this file, removed
// since so that the tree holds one decoder).
//
//   voltree_bench_table_decode STORE... [--repeat N]
//
// The coded bytes are the store's tables coded again by corr_table_encode: the encoder is
// the import's and deterministic, so they are the bytes the store holds (the store hands
// out tables, not their bytes). Times are thread CPU seconds, the best of N passes (the
// machine is shared: the best is the least disturbed). "entries MB" counts the decoded CorrEntry arrays (8 bytes a cell).
#include <time.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "bench/cpu_clock.h"
#include "storage/store.h"
#include "storage/table_coder.h"

namespace voltree {
namespace {

using bench::thread_cpu_seconds;

bool same_entries(const CorrTable& a, const CorrTable& b) {
  return a.entries.size() == b.entries.size() &&
         std::equal(a.entries.begin(), a.entries.end(), b.entries.begin(), [](const CorrEntry& x, const CorrEntry& y) {
           return x.parent == y.parent && x.child == y.child && x.count == y.count;
         });
}

struct StoreTables {
  std::vector<std::string> coded;
  uint64_t cells = 0, bytes = 0, decisions = 0;
};

// The binary decisions the decoder makes on a table (storage/table_coder.h): one per cell
// of the box walked up to the last non-zero one, and per non-zero cell its unary length,
// the two modelled bits and the direct ones.
uint64_t decisions(const CorrTable& t) {
  if (t.entries.empty()) return 0;
  int pmin = 255, pmax = 0, dmin = 255, dmax = -255;
  static std::vector<uint32_t> dense(65536, 0);  // zero between tables
  for (const CorrEntry& e : t.entries) {
    const int d = e.child - e.parent;
    pmin = std::min<int>(pmin, e.parent);
    pmax = std::max<int>(pmax, e.parent);
    dmin = std::min(dmin, d);
    dmax = std::max(dmax, d);
    dense[static_cast<size_t>(e.parent) * 256 + e.child] = e.count;
  }
  uint64_t n = 0, left = t.entries.size();
  for (int d = dmin; d <= dmax && left > 0; ++d)
    for (int p = std::max(pmin, -d); p <= std::min(pmax, 255 - d) && left > 0; ++p) {
      ++n;
      const uint32_t v = dense[static_cast<size_t>(p) * 256 + static_cast<size_t>(p + d)];
      if (v == 0) continue;
      --left;
      const int len = std::bit_width(v);
      n += static_cast<uint64_t>(std::min(len, 31) + (len >= 2) + (len >= 3) + std::max(0, len - 3));
    }
  for (const CorrEntry& e : t.entries) dense[static_cast<size_t>(e.parent) * 256 + e.child] = 0;
  return n;
}

// Every table of the store, coded; fails if the decoder disagrees with the store's table.
Status load_tables(const std::string& path, StoreTables* out) {
  ASSIGN_OR_RETURN(std::unique_ptr<Store> store, Store::Open(path));
  std::vector<NodeId> children;
  RETURN_IF_ERROR(store->for_each_node([&](NodeId n, const NodeRecord&) {
    if (n.level() > 0) children.push_back(n);
    return Status::Ok();
  }));
  CorrTable b;
  for (NodeId c : children) {
    ASSIGN_OR_RETURN(CorrTable t, store->correspondence(c));
    std::string coded = corr_table_encode(t);
    RETURN_IF_ERROR(corr_table_decode(coded, &b));
    if (!same_entries(b, t)) return Status::Corruption("the decoder disagrees on the table of " + c.ToString());
    out->cells += t.entries.size();
    out->decisions += decisions(t);
    out->bytes += coded.size();
    out->coded.push_back(std::move(coded));
  }
  return Status::Ok();
}

std::string loadavg() {
  std::string s;
  if (FILE* f = std::fopen("/proc/loadavg", "r")) {
    char buf[128];
    if (std::fgets(buf, sizeof buf, f)) s = buf;
    std::fclose(f);
  }
  while (!s.empty() && s.back() == '\n') s.pop_back();
  return s;
}

int run(int argc, char** argv) {
  CLI::App app{"Correspondence-table decode throughput of corr_table_decode."};
  std::vector<std::string> paths;
  int repeat = 5;
  app.add_option("STORE", paths, "store directories (format 5 or later)")->required();
  app.add_option("--repeat", repeat, "counted passes over every table")->check(CLI::Range(1, 1000))->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  std::printf("load average before: %s\n", loadavg().c_str());
  std::printf("%-28s %8s %9s %8s %8s | %10s %9s %12s %10s %12s\n", "store", "tables", "cells", "coded MB", "entry MB",
              "tables/s", "us/table", "entry MB/s", "dec./cell", "ns/decision");
  for (const std::string& path : paths) {
    StoreTables st;
    if (Status s = load_tables(path, &st); !s.ok()) {
      std::fprintf(stderr, "voltree_bench_table_decode: %s: %s\n", path.c_str(), s.ToString().c_str());
      return 1;
    }
    if (st.coded.empty()) {
      std::fprintf(stderr, "voltree_bench_table_decode: %s: no correspondence tables\n", path.c_str());
      return 1;
    }
    double best = INFINITY;
    CorrTable t;
    for (int pass = 0; pass < repeat; ++pass) {
      const double c0 = thread_cpu_seconds();
      for (const std::string& coded : st.coded) {
        if (const Status s = corr_table_decode(coded, &t); !s.ok()) {
          std::fprintf(stderr, "voltree_bench_table_decode: %s\n", s.ToString().c_str());
          return 1;
        }
      }
      best = std::min(best, thread_cpu_seconds() - c0);
    }
    const double n = static_cast<double>(st.coded.size());
    const double entry_mb = static_cast<double>(st.cells) * sizeof(CorrEntry) / 1e6;
    std::string name = path;
    if (name.size() > 28) name = "..." + name.substr(name.size() - 25);
    std::printf("%-28s %8zu %9llu %8.2f %8.2f | %10.0f %9.1f %12.0f %10.1f %12.2f\n", name.c_str(), st.coded.size(),
                static_cast<unsigned long long>(st.cells), static_cast<double>(st.bytes) / 1e6, entry_mb, n / best,
                best / n * 1e6, entry_mb / best, static_cast<double>(st.decisions) / static_cast<double>(st.cells),
                best * 1e9 / static_cast<double>(st.decisions));
  }
  std::printf("load average after: %s\n", loadavg().c_str());
  return 0;
}

}  // namespace
}  // namespace voltree

int main(int argc, char** argv) { return voltree::run(argc, argv); }
