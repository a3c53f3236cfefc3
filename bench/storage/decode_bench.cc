// Decode throughput of a store on one core: reconstructs every node of the tree the way a
// cache does (each child from its parent's voxels, depth first, one buffer per level) and
// reports the volume's raw bytes per second of thread CPU time and of wall time.
//
//   voltree_bench_decode STORE [--repeat N] [--json] [--cut N | --threads N]
//
// "total" counts every node decoded (the whole tree, as a full-resolution export does);
// "leaves" counts only the from_parent calls of leaf nodes against the leaves' bytes (what
// refining a cut to full resolution costs when the parents are cached). The first pass
// warms the page cache / LMDB map and is not counted; the best and the median of the
// counted passes are reported (the machine is shared, so the best is the least disturbed).
// --cut N instead rebuilds a view-dependent cut of about N blocks, cold, and counts the
// decodes it takes against the cut's blocks and their ancestors. --threads N compares N
// threads sharing one Reconstructor on neighbouring nodes against spread-out ones.
#include <time.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <thread>
#include <unordered_set>
#include <vector>

#include "bench/cpu_clock.h"
#include "storage/codec.h"
#include "storage/reconstruct.h"
#include "storage/store.h"

namespace voltree {
namespace {

using bench::thread_cpu_seconds;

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

// A view-dependent cut of about n blocks: from the root, the node whose box is nearest to
// `focus` relative to its size is refined first (what a viewer close to that point asks
// for), so the cut spans several levels with many level boundaries.
std::vector<NodeId> focus_cut(const Layout& L, size_t n, const double focus[3]) {
  auto priority = [&](NodeId id) {
    const Box3 w = L.world_box(id);
    double d2 = 0;
    const int64_t lo[3] = {w.lo.x, w.lo.y, w.lo.z}, hi[3] = {w.hi.x, w.hi.y, w.hi.z};
    for (int a = 0; a < 3; ++a) {
      const double c = std::clamp(focus[a], static_cast<double>(lo[a]), static_cast<double>(hi[a]));
      d2 += (c - focus[a]) * (c - focus[a]);
    }
    return static_cast<double>(L.scale(id.level())) / (1.0 + std::sqrt(d2));
  };
  std::vector<NodeId> cut{L.root()};
  while (true) {
    size_t best = cut.size();
    double bp = -1;
    for (size_t i = 0; i < cut.size(); ++i)
      if (!L.is_leaf(cut[i]) && priority(cut[i]) > bp) bp = priority(cut[best = i]);
    if (best == cut.size()) break;
    NodeId kids[8];
    const int k = L.children(cut[best], kids);
    if (cut.size() - 1 + static_cast<size_t>(k) > n) break;
    cut.erase(cut.begin() + static_cast<ptrdiff_t>(best));
    cut.insert(cut.end(), kids, kids + k);
  }
  return cut;
}

// Rebuilds a cut cold, as a viewer's first acquire makes a cache do: every block of the
// cut through reconstruct() (its ancestors from the Reconstructor's cache, decoded on
// the way), coarse levels first. Prints the decodes against the cut's blocks and their
// ancestors (what a store with the apron stored needs: each of them once).
int run_cut(const Store& store, size_t n, int repeat, bool json) {
  const Layout& L = store.layout();
  const Dims3 d = L.dims();
  const double focus[3] = {d.x / 2.0, d.y / 2.0, d.z / 2.0};
  std::vector<NodeId> cut = focus_cut(L, n, focus);
  std::sort(cut.begin(), cut.end(), [](NodeId a, NodeId b) { return a.level() < b.level() || (a.level() == b.level() && a < b); });
  std::unordered_set<NodeId> closure;
  for (NodeId c : cut)
    for (NodeId a = c;; a = L.parent(a)) {
      if (!closure.insert(a).second || a.level() == 0) break;
    }
  int64_t closure_nonconst = 0, levels_lo = 99, levels_hi = 0;
  for (NodeId a : closure) {
    auto r = store.node(a);
    if (r.ok() && !r->is_constant()) ++closure_nonconst;
  }
  for (NodeId c : cut) {
    levels_lo = std::min<int64_t>(levels_lo, c.level());
    levels_hi = std::max<int64_t>(levels_hi, c.level());
  }
  Reconstructor rec(store);
  std::vector<char> out(rec.block_bytes());
  double best = 1e30;
  uint64_t decoded = 0;
  for (int i = 0; i <= std::max(1, repeat); ++i) {
    rec.drop_cache();
    const Reconstructor::Stats before = rec.stats();
    const double c0 = thread_cpu_seconds();
    for (NodeId c : cut) {
      Status s = rec.reconstruct(c, out.data());
      if (!s.ok()) {
        std::fprintf(stderr, "voltree_bench_decode: %s\n", s.ToString().c_str());
        return 1;
      }
    }
    const double t = thread_cpu_seconds() - c0;
    if (i > 0) best = std::min(best, t);
    decoded = rec.stats().decoded - before.decoded;
  }
  const double ratio = static_cast<double>(decoded) / static_cast<double>(std::max<int64_t>(1, closure_nonconst));
  if (json) {
    nlohmann::json j{{"cut", cut.size()}, {"levels", {levels_lo, levels_hi}}, {"closure", closure.size()},
                     {"closure_nonconstant", closure_nonconst}, {"decoded", decoded},
                     {"decodes_per_needed", ratio}, {"cpu_ms_best", best * 1e3}, {"format_version", store.meta().format_version}};
    std::printf("%s\n", j.dump().c_str());
    return 0;
  }
  std::printf("cut of %zu blocks (levels %lld-%lld), %zu with their ancestors (%lld not constant)\n", cut.size(),
              static_cast<long long>(levels_lo), static_cast<long long>(levels_hi), closure.size(),
              static_cast<long long>(closure_nonconst));
  std::printf("  cold rebuild: %llu decodes (%.2f per block needed), %.2f ms CPU (best of %d), format %d\n",
              static_cast<unsigned long long>(decoded), ratio, best * 1e3, std::max(1, repeat),
              store.meta().format_version);
  return 0;
}

// The entropy stage alone: every non-constant node's detail section decoded into its
// byte planes (zstd and the escapes or sparse high bytes, as the decoder runs them), and
// nothing else. The best of `repeat` passes in CPU seconds: no decode can be faster.
Result<double> entropy_only(const Store& store, int repeat) {
  std::vector<NodeId> nodes;
  RETURN_IF_ERROR(store.for_each_node([&](NodeId n, const NodeRecord& r) {
    if (!r.is_constant() && n.level() > 0) nodes.push_back(n);
    return Status::Ok();
  }));
  const size_t nv = static_cast<size_t>(store.layout().block().count() - store.layout().block().count() / 8);
  double best = INFINITY;
  for (int i = 0; i <= std::max(1, repeat); ++i) {
    const double c0 = thread_cpu_seconds();
    for (NodeId n : nodes)
      RETURN_IF_ERROR(store.read_coefficients(n, [&](std::string_view coef) {
        size_t pos = 6;  // codec.h: format, kind, length
        SectionPlanes planes;
        return decode_section_planes(coef, &pos, nv, 8, &planes);
      }));
    if (i > 0) best = std::min(best, thread_cpu_seconds() - c0);
  }
  return best;
}

// Several threads sharing one Reconstructor (as the daemon's workers do) rebuild every
// level, cold, coarse to fine, each node through reconstruct(). "adjacent": thread t takes
// the level's nodes t, t + N, ... in key order, so threads work side by side and wait for
// the apron neighbours another is decoding (what a FIFO of a cut's blocks gives the
// workers); "spread": thread t takes the t-th contiguous range, so they work apart (what
// the daemon's dispatch now aims for, daemon/cache.cc). Best wall seconds of `repeat`.
int run_threads(const Store& store, int threads, int repeat, bool json) {
  const Layout& L = store.layout();
  double best[2] = {INFINITY, INFINITY};
  for (int rep = 0; rep <= std::max(1, repeat); ++rep)
    for (int spread = 0; spread < 2; ++spread) {
      Reconstructor rec(store);
      std::vector<std::vector<char>> bufs(static_cast<size_t>(threads), std::vector<char>(rec.block_bytes()));
      std::atomic<bool> failed{false};
      const auto t0 = std::chrono::steady_clock::now();
      for (int l = 0; l < L.levels(); ++l) {
        const std::vector<NodeId> nodes = L.level_nodes(l);
        const size_t n = nodes.size(), per = (n + static_cast<size_t>(threads) - 1) / static_cast<size_t>(threads);
        std::vector<std::thread> pool;
        for (int t = 0; t < threads; ++t)
          pool.emplace_back([&, t] {
            const size_t tt = static_cast<size_t>(t);
            for (size_t k = 0; k < per; ++k) {
              const size_t i = spread ? tt * per + k : k * static_cast<size_t>(threads) + tt;
              if (i >= n) break;
              if (!rec.reconstruct(nodes[i], bufs[tt].data()).ok()) failed = true;
            }
          });
        for (auto& th : pool) th.join();
      }
      const double sec = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      if (failed) {
        std::fprintf(stderr, "voltree_bench_decode: a rebuild failed\n");
        return 1;
      }
      if (rep > 0) best[spread] = std::min(best[spread], sec);
    }
  const double mb = static_cast<double>(store.meta().raw_bytes) / 1e6;
  if (json) {
    nlohmann::json j{{"threads", threads}, {"adjacent_mb_per_s_wall", mb / best[0]}, {"spread_mb_per_s_wall", mb / best[1]}};
    std::printf("%s\n", j.dump().c_str());
    return 0;
  }
  std::printf("%d threads, one Reconstructor, every level cold (wall, best of %d):\n", threads, std::max(1, repeat));
  std::printf("  adjacent nodes: %7.0f MB/s\n  spread out    : %7.0f MB/s (%.2fx)\n", mb / best[0], mb / best[1],
              best[0] / best[1]);
  return 0;
}

int run(int argc, char** argv) {
  CLI::App app{"Single-core decode throughput of a voltree store (every node from its parent)."};
  std::string path;
  int repeat = 5;
  bool json = false;
  app.add_option("STORE", path, "store directory")->required();
  app.add_option("--repeat", repeat, "counted passes after one warm-up pass")->capture_default_str();
  size_t cut = 0;
  app.add_flag("--json", json, "print one JSON object");
  app.add_option("--cut", cut, "rebuild a view-dependent cut of about N blocks instead of the whole tree");
  int threads = 0;
  app.add_option("--threads", threads,
                 "instead: N threads sharing one Reconstructor rebuild every level, adjacent vs spread out")
      ->check(CLI::Range(2, 64));
  CLI11_PARSE(app, argc, argv);

  auto store = Store::Open(path);
  if (!store.ok()) {
    std::fprintf(stderr, "voltree_bench_decode: %s\n", store.status().ToString().c_str());
    return 1;
  }
  if (cut > 0) return run_cut(**store, cut, repeat, json);
  if (threads > 0) return run_threads(**store, threads, repeat, json);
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
  auto entropy = entropy_only(**store, repeat);
  if (!entropy.ok()) {
    std::fprintf(stderr, "voltree_bench_decode: %s\n", entropy.status().ToString().c_str());
    return 1;
  }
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
                     {"decodes_per_node", decodes_per_node},
                     {"entropy_mb_per_s_cpu_best", mb / *entropy}};
    std::printf("%s\n", j.dump().c_str());
    return 0;
  }
  std::printf("%s: %lld nodes (%lld leaves), %.1f MB raw, %zu passes\n", path.c_str(),
              static_cast<long long>(passes[0].nodes), static_cast<long long>(passes[0].leaves), mb,
              passes.size());
  std::printf("  whole tree : %7.0f MB/s per core (CPU, best)  %7.0f (median)  %7.0f (wall, best)\n",
              mb / cpu_best, mb / cpu_med, mb / wall_best);
  std::printf("  leaves only: %7.0f MB/s per core (CPU, best)  %7.0f (median)\n", mb / leaf_best, mb / leaf_med);
  std::printf("  entropy only: %5.0f MB/s per core (CPU, best): the sections alone, the bound on both\n",
              mb / *entropy);
  std::printf("  format %d, %.3f decodes per node\n", m.format_version, decodes_per_node);
  return 0;
}

}  // namespace
}  // namespace voltree

int main(int argc, char** argv) { return voltree::run(argc, argv); }
