// Decode throughput of a store on one core: reconstructs every node of the tree the way a
// cache does (each child from its parent's voxels, depth first, one buffer per level) and
// reports the volume's raw bytes per second of thread CPU time and of wall time.
//
//   voltree_bench_decode STORE [--repeat N] [--json]
//
// "total" counts every node decoded (the whole tree, as a full-resolution export does);
// "leaves" counts only the from_parent calls of leaf nodes against the leaves' bytes (what
// refining a cut to full resolution costs when the parents are cached). The first pass
// warms the page cache / LMDB map and is not counted; the best and the median of the
// counted passes are reported (the machine is shared, so the best is the least disturbed).
#include <time.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <vector>

#include "storage/reconstruct.h"
#include "storage/store.h"

namespace voltree {
namespace {

double thread_cpu_seconds() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

struct Pass {
  double wall = 0, cpu = 0;  // whole tree
  double leaf_cpu = 0;       // leaf from_parent calls only
  int64_t nodes = 0, leaves = 0;
};

class TreeWalk {
 public:
  TreeWalk(const Store& store, const Reconstructor& rec) : store_(store), rec_(rec) {
    bufs_.resize(static_cast<size_t>(store.layout().levels()));
    for (auto& b : bufs_) b.resize(rec.block_bytes());
  }

  Status run(Pass* p) {
    auto t0 = std::chrono::steady_clock::now();
    double c0 = thread_cpu_seconds();
    RETURN_IF_ERROR(visit(store_.layout().root(), nullptr, p));
    p->cpu = thread_cpu_seconds() - c0;
    p->wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return Status::Ok();
  }

 private:
  Status visit(NodeId n, const void* parent, Pass* p) {
    void* out = bufs_[static_cast<size_t>(n.level())].data();
    const bool leaf = store_.layout().is_leaf(n);
    const double c0 = leaf ? thread_cpu_seconds() : 0;
    RETURN_IF_ERROR(rec_.from_parent(n, parent, out));
    ++p->nodes;
    if (leaf) {
      p->leaf_cpu += thread_cpu_seconds() - c0;
      ++p->leaves;
      return Status::Ok();
    }
    NodeId kids[8];
    const int k = store_.layout().children(n, kids);
    for (int i = 0; i < k; ++i) RETURN_IF_ERROR(visit(kids[i], out, p));
    return Status::Ok();
  }

  const Store& store_;
  const Reconstructor& rec_;
  std::vector<std::vector<char>> bufs_;
};

int run(int argc, char** argv) {
  CLI::App app{"Single-core decode throughput of a voltree store (every node from its parent)."};
  std::string path;
  int repeat = 5;
  bool json = false;
  app.add_option("STORE", path, "store directory")->required();
  app.add_option("--repeat", repeat, "counted passes after one warm-up pass")->capture_default_str();
  app.add_flag("--json", json, "print one JSON object");
  CLI11_PARSE(app, argc, argv);

  auto store = Store::Open(path);
  if (!store.ok()) {
    std::fprintf(stderr, "voltree_bench_decode: %s\n", store.status().ToString().c_str());
    return 1;
  }
  Reconstructor rec(**store);
  TreeWalk walk(**store, rec);
  std::vector<Pass> passes;
  for (int i = 0; i <= std::max(1, repeat); ++i) {
    Pass p;
    rec.drop_cache();  // every pass starts cold: each node's interior decoded once per pass
    Status s = walk.run(&p);
    if (!s.ok()) {
      std::fprintf(stderr, "voltree_bench_decode: %s\n", s.ToString().c_str());
      return 1;
    }
    if (i > 0) passes.push_back(p);
  }
  const StoreMeta& m = (*store)->meta();
  // Format 3 assembles each apron from the neighbours: decodes per node > 1 would mean
  // neighbours decoded again (cache too small for the walk's front).
  const Reconstructor::Stats st = rec.stats();
  const double decodes_per_node = static_cast<double>(st.decoded) /
                                  static_cast<double>((passes.size() + 1) * static_cast<size_t>(passes[0].nodes));
  const double mb = static_cast<double>(m.raw_bytes) / 1e6;
  auto best_median = [&](auto key) {
    std::vector<double> v;
    for (const Pass& p : passes) v.push_back(key(p));
    std::sort(v.begin(), v.end());
    return std::pair<double, double>{v.front(), v[v.size() / 2]};
  };
  auto [cpu_best, cpu_med] = best_median([](const Pass& p) { return p.cpu; });
  auto [wall_best, wall_med] = best_median([](const Pass& p) { return p.wall; });
  auto [leaf_best, leaf_med] = best_median([](const Pass& p) { return p.leaf_cpu; });
  if (json) {
    nlohmann::json j{{"store", path},
                     {"raw_bytes", m.raw_bytes},
                     {"nodes", passes[0].nodes},
                     {"leaves", passes[0].leaves},
                     {"passes", passes.size()},
                     {"cpu_s_best", cpu_best},
                     {"cpu_s_median", cpu_med},
                     {"wall_s_best", wall_best},
                     {"mb_per_s_cpu_best", mb / cpu_best},
                     {"mb_per_s_cpu_median", mb / cpu_med},
                     {"mb_per_s_wall_best", mb / wall_best},
                     {"mb_per_s_wall_median", mb / wall_med},
                     {"leaf_mb_per_s_cpu_best", mb / leaf_best},
                     {"leaf_mb_per_s_cpu_median", mb / leaf_med},
                     {"format_version", m.format_version},
                     {"decodes_per_node", decodes_per_node}};
    std::printf("%s\n", j.dump().c_str());
    return 0;
  }
  std::printf("%s: %lld nodes (%lld leaves), %.1f MB raw, %zu passes\n", path.c_str(),
              static_cast<long long>(passes[0].nodes), static_cast<long long>(passes[0].leaves), mb,
              passes.size());
  std::printf("  whole tree : %7.0f MB/s per core (CPU, best)  %7.0f (median)  %7.0f (wall, best)\n",
              mb / cpu_best, mb / cpu_med, mb / wall_best);
  std::printf("  leaves only: %7.0f MB/s per core (CPU, best)  %7.0f (median)\n", mb / leaf_best, mb / leaf_med);
  std::printf("  format %d, %.3f decodes per node\n", m.format_version, decodes_per_node);
  return 0;
}

}  // namespace
}  // namespace voltree

int main(int argc, char** argv) { return voltree::run(argc, argv); }
