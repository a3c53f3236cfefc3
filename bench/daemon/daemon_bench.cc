// voltreed benchmarks (issue 4), side by side in one run, printed as tables:
//   A. warm acquire of a 1000-block cut through the daemon BlockSource: p50/p90/p99/max
//      (target p99 <= 200 us), and the wire-level Client::acquire alone;
//   B. throughput with 1, 2, 4, 8 client processes acquiring the warm cut, as zero-copy
//      views and with every byte read;
//   C. the miss path: a cold cache rebuilding every node of a store, MB/s per worker
//      (target >= 500 MB/s per worker), beside the same from_parent rebuilds in-process;
//   D. the same reconstructed blocks served to the same client processes by redis-server
//      and memcached on Unix sockets (started here, stopped afterwards): blocks/s and the
//      ratio (target >= 20x);
//   F. slot size classes (--classes): the blocks of --miss-store one daemon holds in
//      --classes-mem, alone and beside --beside (another block size); C then runs with the
//      daemon serving both.
// Every server is started by this program in --work and stopped before it exits.
#include <fcntl.h>
#include <hiredis/hiredis.h>
#include <libmemcached/memcached.h>
#include <pwd.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "bench/cpu_clock.h"
#include "client/client.h"
#include "client/daemon_block_source.h"
#include "storage/reconstruct.h"
#include "storage/store.h"

namespace voltree::bench {
namespace {

using Clock = std::chrono::steady_clock;
double secs(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

// ---- processes -----------------------------------------------------------------------

// Servers still running when the program exits early are stopped by an atexit handler.
std::vector<pid_t>& servers() {
  static std::vector<pid_t> v;
  return v;
}
void stop(pid_t pid);
void stop_all_servers() {
  auto v = servers();
  for (pid_t p : v) stop(p);
}

pid_t spawn(const std::vector<std::string>& argv, const std::string& log) {
  static bool registered = (std::atexit(stop_all_servers), true);
  (void)registered;
  pid_t pid = ::fork();
  if (pid == 0) {
    int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (fd >= 0) {
      ::dup2(fd, 1);
      ::dup2(fd, 2);
    }
    std::vector<char*> a;
    for (const auto& s : argv) a.push_back(const_cast<char*>(s.c_str()));
    a.push_back(nullptr);
    ::execv(a[0], a.data());
    ::_exit(127);
  }
  servers().push_back(pid);
  return pid;
}

void stop(pid_t pid) {
  if (pid <= 0) return;
  auto& v = servers();
  v.erase(std::remove(v.begin(), v.end(), pid), v.end());
  ::kill(pid, SIGTERM);
  for (int i = 0; i < 2000; ++i) {
    if (::waitpid(pid, nullptr, WNOHANG) == pid) return;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  ::kill(pid, SIGKILL);
  ::waitpid(pid, nullptr, 0);
}

struct Daemon {
  pid_t pid = -1;
  std::string socket;
  Daemon(const std::string& bin, const std::string& work, const std::string& name,
         std::vector<std::string> args) {
    socket = work + "/" + name + ".sock";
    std::vector<std::string> argv = {bin, "--socket", socket};
    argv.insert(argv.end(), args.begin(), args.end());
    pid = spawn(argv, work + "/" + name + ".log");
    for (int i = 0; i < 3000; ++i) {
      if (client::Client::Connect(socket, std::chrono::milliseconds(500)).ok()) return;
      if (::waitpid(pid, nullptr, WNOHANG) == pid) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    std::fprintf(stderr, "daemon_bench: voltreed did not start; see %s/%s.log\n", work.c_str(),
                 name.c_str());
    std::exit(1);
  }
  ~Daemon() { stop(pid); }
};

// Forked workers that start together on a byte and report one double each.
std::vector<double> run_clients(int n, const std::function<double()>& body) {
  std::vector<pid_t> pids;
  std::vector<int> go(n), res(n);
  for (int i = 0; i < n; ++i) {
    int g[2], r[2];
    if (::pipe(g) != 0 || ::pipe(r) != 0) std::exit(1);
    pid_t p = ::fork();
    if (p == 0) {
      char b;
      if (::read(g[0], &b, 1) != 1) ::_exit(1);
      double v = body();
      if (::write(r[1], &v, sizeof(v)) != sizeof(v)) ::_exit(1);
      ::_exit(0);
    }
    ::close(g[0]);
    ::close(r[1]);
    go[i] = g[1];
    res[i] = r[0];
    pids.push_back(p);
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(100));  // let them connect
  for (int fd : go) {
    if (::write(fd, "g", 1) != 1) std::exit(1);
    ::close(fd);
  }
  std::vector<double> out;
  for (int i = 0; i < n; ++i) {
    double v = 0;
    if (::read(res[i], &v, sizeof(v)) != sizeof(v)) v = -1;
    ::close(res[i]);
    ::waitpid(pids[i], nullptr, 0);
    out.push_back(v);
  }
  return out;
}

[[noreturn]] void die(const Status& s) {
  std::fprintf(stderr, "daemon_bench: %s\n", s.ToString().c_str());
  std::exit(1);
}

uint64_t touch(const void* p, size_t n) {
  const auto* w = static_cast<const uint64_t*>(p);
  uint64_t s = 0;
  for (size_t i = 0; i < n / 8; ++i) s += w[i];
  return s;
}
volatile uint64_t g_sink;

double pct(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1) + 0.5))];
}

// ---- options -------------------------------------------------------------------------

struct Options {
  std::string store, miss_store, work = "/tmp/voltree-bench-daemon", voltreed;
  int cut = 1000, iters = 3000;
  std::vector<int> clients = {1, 2, 4, 8};
  std::vector<int> workers = {1, 2};
  double seconds = 2;
  bool compare = true;
  bool miss_only = false;
  // F (and C): the daemon also serves this store, of another block size (slot classes).
  std::string beside;
  uint64_t classes_mem = 64ull << 20;
};

std::vector<NodeId> the_cut(const Layout& L, int n) {
  std::vector<NodeId> cut;
  for (int l = L.levels() - 1; l >= 0 && static_cast<int>(cut.size()) < n; --l) {
    for (NodeId id : L.level_nodes(l)) {
      if (static_cast<int>(cut.size()) == n) break;
      cut.push_back(id);
    }
  }
  return cut;
}

// ---- A + B ---------------------------------------------------------------------------

double voltreed_client(const std::string& socket, const std::string& store,
                       const std::vector<NodeId>& cut, double seconds, bool read_bytes,
                       uint32_t block_bytes) {
  auto c = client::Client::Connect(socket);
  if (!c.ok()) return -1;
  auto src = client::DaemonBlockSource::Open(*c, store);
  if (!src.ok()) return -1;
  uint64_t blocks = 0, sink = 0;
  auto end = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                std::chrono::duration<double>(seconds));
  auto t0 = Clock::now();
  while (Clock::now() < end) {
    auto l = (*src)->acquire(cut);
    if (!l.ok() || !(*l)->wait_all(std::chrono::seconds(30)).ok()) return -1;
    if (read_bytes) {
      for (const auto& v : (*l)->ready()) sink += touch(v.voxels, block_bytes);
    }
    blocks += (*l)->ready().size();
  }
  g_sink = sink;
  return blocks / secs(Clock::now() - t0);
}

nlohmann::json bench_acquire(const Options& o, const Daemon& d, const std::vector<NodeId>& cut) {
  auto c = client::Client::Connect(d.socket);
  auto src = client::DaemonBlockSource::Open(*c, o.store);
  if (!src.ok()) {
    std::fprintf(stderr, "daemon_bench: %s\n", src.status().ToString().c_str());
    std::exit(1);
  }
  {
    auto warm = (*src)->acquire(cut);
    if (!warm.ok() || !(*warm)->wait_all(std::chrono::seconds(120)).ok()) std::exit(1);
  }
  std::vector<double> us, wire_us;
  for (int i = 0; i < o.iters + 100; ++i) {
    auto t0 = Clock::now();
    auto l = (*src)->acquire(cut);
    auto t1 = Clock::now();
    if (!l.ok() || (*l)->pending() != 0 || (*l)->ready().size() != cut.size()) {
      std::fprintf(stderr, "daemon_bench: the warm cut is not all resident\n");
      std::exit(1);
    }
    if (i >= 100) us.push_back(secs(t1 - t0) * 1e6);
  }
  // The wire alone: Client::acquire + release, no views.
  const auto& info = (*src)->dataset();
  std::vector<client::wire::CutEntry> e;
  for (size_t i = 0; i < cut.size(); ++i) e.push_back({cut[i].raw(), 1.0f});
  for (int i = 0; i < o.iters + 100; ++i) {
    auto t0 = Clock::now();
    auto a = (*c)->acquire(info.id, e.data(), static_cast<uint32_t>(e.size()));
    auto t1 = Clock::now();
    if (!a.ok()) std::exit(1);
    if (!(*c)->release(a->lease).ok()) std::exit(1);
    if (i >= 100) wire_us.push_back(secs(t1 - t0) * 1e6);
  }
  // The floor: a round trip that carries no blocks.
  std::vector<double> rt_us;
  for (int i = 0; i < o.iters + 100; ++i) {
    auto t0 = Clock::now();
    if (!(*c)->stats().ok()) std::exit(1);
    if (i >= 100) rt_us.push_back(secs(Clock::now() - t0) * 1e6);
  }
  std::printf("\n## A. Warm acquire of a %zu-block cut (%d acquires each)\n\n", cut.size(), o.iters);
  std::printf("| path | p50 us | p90 us | p99 us | max us |\n|---|---|---|---|---|\n");
  std::printf("| DaemonBlockSource::acquire (views) | %.1f | %.1f | %.1f | %.1f |\n",
              pct(us, 0.5), pct(us, 0.9), pct(us, 0.99), pct(us, 1.0));
  std::printf("| Client::acquire (wire only) | %.1f | %.1f | %.1f | %.1f |\n", pct(wire_us, 0.5),
              pct(wire_us, 0.9), pct(wire_us, 0.99), pct(wire_us, 1.0));
  std::printf("| stats round trip (no blocks: the floor) | %.1f | %.1f | %.1f | %.1f |\n",
              pct(rt_us, 0.5), pct(rt_us, 0.9), pct(rt_us, 0.99), pct(rt_us, 1.0));
  double load[3] = {0, 0, 0};
  if (FILE* f = std::fopen("/proc/loadavg", "r")) {
    if (std::fscanf(f, "%lf %lf %lf", &load[0], &load[1], &load[2]) != 3) load[0] = -1;
    std::fclose(f);
  }
  std::printf("\nload average during the run: %.2f (%u cores)\n", load[0],
              std::thread::hardware_concurrency());
  std::printf("target: p99 <= 200 us -> %s\n", pct(us, 0.99) <= 200 ? "met" : "NOT met");
  return {{"cut", cut.size()},          {"p50_us", pct(us, 0.5)},
          {"p90_us", pct(us, 0.9)},     {"p99_us", pct(us, 0.99)},
          {"max_us", pct(us, 1.0)},     {"wire_p50_us", pct(wire_us, 0.5)},
          {"wire_p99_us", pct(wire_us, 0.99)}, {"roundtrip_p50_us", pct(rt_us, 0.5)},
          {"roundtrip_p99_us", pct(rt_us, 0.99)}, {"loadavg", load[0]}};
}

// ---- C -------------------------------------------------------------------------------

// CPU time of a whole process so far, every thread (live or exited) included, in seconds:
// the sum of its threads' run times (/proc/PID/task/*/schedstat, nanoseconds) plus what
// exited threads left in /proc/PID/stat (clock ticks). The daemon's workers all live as
// long as the daemon, so the schedstat sum is the whole of it here.
// main_only: the main thread's alone (the daemon's server loop runs on it).
double process_cpu_s(pid_t pid, bool main_only = false) {
  double ns = 0;
  std::error_code ec;
  const std::string dir = "/proc/" + std::to_string(pid) + "/task";
  for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
    if (main_only && e.path().filename() != std::to_string(pid)) continue;
    if (FILE* f = std::fopen((e.path() / "schedstat").c_str(), "r")) {
      unsigned long long run = 0;
      if (std::fscanf(f, "%llu", &run) == 1) ns += static_cast<double>(run);
      std::fclose(f);
    }
  }
  return ns * 1e-9;
}

// Minor page faults of a process so far (/proc/PID/stat field 10: all its threads).
uint64_t process_minflt(pid_t pid) {
  std::string path = "/proc/" + std::to_string(pid) + "/stat";
  FILE* f = std::fopen(path.c_str(), "r");
  if (!f) return 0;
  char buf[1024];
  size_t n = std::fread(buf, 1, sizeof(buf) - 1, f);
  std::fclose(f);
  buf[n] = 0;
  const char* p = std::strrchr(buf, ')');  // the command name may hold spaces
  unsigned long long minflt = 0;
  if (p && std::sscanf(p + 2, "%*c %*d %*d %*d %*d %*d %*u %llu", &minflt) != 1) minflt = 0;
  return minflt;
}

std::string loadavg() {
  std::string s;
  if (FILE* f = std::fopen("/proc/loadavg", "r")) {
    char buf[128] = {};
    if (std::fgets(buf, sizeof(buf), f)) s = buf;
    std::fclose(f);
  }
  while (!s.empty() && s.back() == '\n') s.pop_back();
  return s;
}

// Every node of the layout, level by level (root first).
std::vector<NodeId> all_nodes(const Layout& L) {
  std::vector<NodeId> all;
  for (int l = 0; l < L.levels(); ++l) {
    auto v = L.level_nodes(l);
    all.insert(all.end(), v.begin(), v.end());
  }
  return all;
}

nlohmann::json bench_miss(const Options& o) {
  auto st = Store::Open(o.miss_store);
  if (!st.ok()) std::exit(1);
  const Layout& L = (*st)->layout();
  const std::vector<NodeId> all = all_nodes(L);
  Reconstructor rec(**st);
  const uint64_t bb = rec.block_bytes();
  const uint64_t total = bb * all.size();
  // In-process baseline: every node from its parent, one thread, no daemon.
  std::vector<std::vector<uint8_t>> buf(all.size(), std::vector<uint8_t>(bb));
  std::unordered_map<uint64_t, size_t> at;
  for (size_t i = 0; i < all.size(); ++i) at[all[i].raw()] = i;
  auto cpu_s = [] { return bench::thread_cpu_seconds(); };
  std::vector<size_t> parent_of(all.size(), 0);
  for (size_t i = 0; i < all.size(); ++i) {
    if (all[i].level() > 0) parent_of[i] = at[L.parent(all[i]).raw()];
  }
  auto rebuild = [&](size_t i) {
    const void* parent = all[i].level() == 0 ? nullptr : buf[parent_of[i]].data();
    if (Status s = rec.from_parent(all[i], parent, buf[i].data()); !s.ok()) die(s);
  };
  double best_local = 1e9, best_local_cpu = 1e9, first_pass_cpu = 0;
  for (int rep = 0; rep < 4; ++rep) {
    // The first pass is this process's first touch of the store's pages and of the
    // Reconstructor's memory: reported apart, not counted in the baseline.
    rec.drop_cache();  // cold, as the daemon starts: the aprons' neighbours rebuilt too
    auto t0 = Clock::now();
    double c0 = cpu_s();
    for (size_t i = 0; i < all.size(); ++i) rebuild(i);
    if (rep == 0) {
      first_pass_cpu = cpu_s() - c0;
      continue;
    }
    best_local = std::min(best_local, secs(Clock::now() - t0));
    best_local_cpu = std::min(best_local_cpu, cpu_s() - c0);
  }
  // The same rebuilds on as many threads as the daemon has workers, sharing the one
  // Reconstructor as the workers do: each level split into one run of nodes a thread, so
  // that the threads work apart as the daemon spreads its jobs (neighbours rebuilt side by
  // side wait for each other's claims); a level starts when its parents are all rebuilt.
  // Beside the daemon's row it tells what
  // the daemon adds at that thread count from what the machine does to any such rebuild
  // (on 2 vCPUs, the rebuilds' own slowdown when two run at once).
  std::vector<size_t> level_end;
  for (size_t i = 0; i < all.size(); ++i)
    if (i + 1 == all.size() || all[i + 1].level() != all[i].level()) level_end.push_back(i + 1);
  struct LocalRun {
    double wall = 1e9, cpu = 1e9;
  };
  auto threaded = [&](int threads) {
    LocalRun best;
    for (int rep = 0; rep < 4; ++rep) {
      rec.drop_cache();
      std::vector<double> cpu(threads, 0);
      auto t0 = Clock::now();
      size_t begin = 0;
      for (size_t end : level_end) {
        std::vector<std::thread> pool;
        for (int t = 0; t < threads; ++t)
          pool.emplace_back([&, t, begin, end] {
            const double c0 = cpu_s();
            const size_t n = end - begin;
            for (size_t i = begin + n * t / threads; i < begin + n * (t + 1) / threads; ++i) rebuild(i);
            cpu[t] += cpu_s() - c0;
          });
        for (auto& th : pool) th.join();
        begin = end;
      }
      if (rep == 0) continue;
      best.wall = std::min(best.wall, secs(Clock::now() - t0));
      double sum = 0;
      for (double c : cpu) sum += c;
      best.cpu = std::min(best.cpu, sum);
    }
    return best;
  };
  std::vector<std::pair<int, LocalRun>> local_threads;
  for (int w : o.workers)
    if (w > 1) local_threads.emplace_back(w, threaded(w));
  buf.clear();
  nlohmann::json rows = nlohmann::json::array();
  const double local_cpu_mbs = total / best_local_cpu / 1e6;
  std::printf("\n## C. Miss path: a cold cache rebuilds all %zu nodes of %s (%.1f MB with apron)%s%s\n\n",
              all.size(), o.miss_store.c_str(), total / 1e6,
              o.beside.empty() ? "" : ", the daemon serving beside it ", o.beside.c_str());
  std::printf("load average before: %s\n\n", loadavg().c_str());
  std::printf("| rebuilt by | wall s | MB/s | MB/s per worker | CPU s | MB/s per CPU second | "
              "MB/s per worker CPU second | vs in-process (CPU) | minor faults |\n"
              "|---|---|---|---|---|---|---|---|---|\n");
  std::printf("| in-process from_parent, 1 thread (baseline) | %.3f | %.0f | %.0f | %.3f | %.0f | "
              "%.0f | 1.00x | - |\n",
              best_local, total / best_local / 1e6, total / best_local / 1e6, best_local_cpu,
              local_cpu_mbs, local_cpu_mbs);
  std::printf("| in-process from_parent, 1 thread, the process's first pass | - | - | - | %.3f | %.0f | %.0f | "
              "%.2fx | - |\n",
              first_pass_cpu, total / first_pass_cpu / 1e6, total / first_pass_cpu / 1e6,
              first_pass_cpu / best_local_cpu);
  for (const auto& [w, run] : local_threads) {
    const double mbs = total / run.cpu / 1e6;
    std::printf("| in-process from_parent, %d threads | %.3f | %.0f | %.0f | %.3f | %.0f | %.0f | %.2fx | - |\n", w,
                run.wall, total / run.wall / 1e6, total / run.wall / 1e6 / w, run.cpu, mbs, mbs,
                local_cpu_mbs / mbs);
  }
  const uint64_t mem = std::max<uint64_t>(512ull << 20, 3 * total);
  for (int w : o.workers) {
    // The best of three fresh daemons by the daemon's CPU time (what the load on a shared
    // machine does not inflate); its wall time beside it.
    double best = 1e9, best_cpu = 1e9, best_server = 0, worker_mbs = 0;
    uint64_t faults = 0;
    for (int rep = 0; rep < 3; ++rep) {
      std::vector<std::string> args = {"--mem", std::to_string(mem), "--disk", "0", "--workers",
                                       std::to_string(w), "--no-prefetch", o.miss_store};
      if (!o.beside.empty()) args.push_back(o.beside);
      Daemon d(o.voltreed, o.work, "miss" + std::to_string(w), args);
      auto c = client::Client::Connect(d.socket);
      auto src = client::DaemonBlockSource::Open(*c, o.miss_store);
      if (!src.ok()) std::exit(1);
      // DAEMON_BENCH_PERF=DIR: record the daemon's miss path with perf (a profile, not a
      // number: the rates of such a run are not the daemon's).
      pid_t perf = -1;
      if (const char* dir = std::getenv("DAEMON_BENCH_PERF")) {
        const std::string out = std::string(dir) + "/miss" + std::to_string(w) + "-" +
                                std::to_string(rep) + ".perf.data";
        perf = spawn({"/usr/bin/perf", "record", "-e", "cpu-clock", "-F", "2000", "--call-graph", "dwarf", "-p",
                      std::to_string(d.pid), "-o", out},
                     out + ".log");
        std::this_thread::sleep_for(std::chrono::milliseconds(1500));  // perf attaches
      }
      const double cpu0 = process_cpu_s(d.pid), server0 = process_cpu_s(d.pid, true);
      const uint64_t flt0 = process_minflt(d.pid);
      auto t0 = Clock::now();
      auto l = (*src)->acquire(all);
      if (!l.ok() || !(*l)->wait_all(std::chrono::seconds(600)).ok()) std::exit(1);
      double s = secs(Clock::now() - t0);
      if (perf > 0) {
        ::kill(perf, SIGINT);
        servers().erase(std::remove(servers().begin(), servers().end(), perf), servers().end());
        ::waitpid(perf, nullptr, 0);
      }
      const double cpu = process_cpu_s(d.pid) - cpu0, server = process_cpu_s(d.pid, true) - server0;
      const uint64_t flt = process_minflt(d.pid) - flt0;
      auto stats = (*c)->stats();
      uint64_t rb = 0, rns = 0;
      for (auto& [k, v] : *stats) {
        if (k == "reconstruct_bytes") rb = v;
        if (k == "reconstruct_ns") rns = v;
      }
      best = std::min(best, s);
      if (cpu < best_cpu) {
        best_cpu = cpu;
        best_server = server;
        worker_mbs = rns ? rb / (rns / 1e9) / 1e6 : 0;
        faults = flt;
      }
    }
    const double cpu_mbs = total / best_cpu / 1e6;
    // Against the in-process rebuild on as many threads, where there is one.
    char same_threads[48] = "";
    for (const auto& [t, run] : local_threads)
      if (t == w) std::snprintf(same_threads, sizeof same_threads, " (%.2fx of %d threads)", (total / run.cpu / 1e6) / cpu_mbs, t);
    std::printf("| voltreed --workers %d | %.3f | %.0f | %.0f | %.3f (server %.3f) | %.0f | %.0f | %.2fx%s | %llu |\n",
                w, best, total / best / 1e6, total / best / 1e6 / w, best_cpu, best_server, cpu_mbs,
                worker_mbs, local_cpu_mbs / cpu_mbs, same_threads, static_cast<unsigned long long>(faults));
    std::fflush(stdout);
    rows.push_back({{"workers", w}, {"wall_s", best}, {"mb_per_s", total / best / 1e6},
                    {"mb_per_s_per_worker", total / best / 1e6 / w}, {"cpu_s", best_cpu},
                    {"mb_per_cpu_s", cpu_mbs}, {"server_cpu_s", best_server}, {"worker_time_mb_per_s", worker_mbs},
                    {"minor_faults", faults}});
  }
  std::printf("\nload average after: %s\n", loadavg().c_str());
  std::printf("CPU s: the daemon's process CPU time (all threads: server and workers) from the "
              "acquire to the last block ready, the server thread's in brackets; per worker CPU second: bytes / the workers' "
              "rebuild CPU time (reconstruct_ns). vs in-process: the baseline's MB/s per CPU "
              "second over the daemon's. The baseline is the best of three passes after the "
              "process's first (which touches the store's pages and the Reconstructor's "
              "memory for the first time: its row); each daemon is a fresh process. Wall: best of 3, CPU: the run with the least CPU.\n");
  std::printf("target: >= 500 MB/s per worker CPU second, within 1.5x of in-process\n");
  nlohmann::json local = nlohmann::json::array();
  for (const auto& [t, run] : local_threads)
    local.push_back({{"threads", t}, {"wall_s", run.wall}, {"mb_per_cpu_s", total / run.cpu / 1e6}});
  return {{"store", o.miss_store}, {"nodes", all.size()}, {"bytes", total},
          {"local_mb_per_s", total / best_local / 1e6},
          {"local_mb_per_cpu_s", local_cpu_mbs}, {"local_first_pass_cpu_s", first_pass_cpu},
          {"local_threads", local}, {"daemon", rows}};
}

// ---- D -------------------------------------------------------------------------------

struct Loaded {
  std::vector<std::string> keys;
  std::vector<std::string> values;
};

Loaded load_blocks(const std::string& store, const std::vector<NodeId>& cut) {
  auto st = Store::Open(store);
  if (!st.ok()) die(st.status());
  Reconstructor rec(**st);
  Loaded l;
  for (NodeId n : cut) {
    std::string v(rec.block_bytes(), '\0');
    if (Status s = rec.reconstruct(n, v.data()); !s.ok()) die(s);
    l.keys.push_back("vt:" + std::to_string(n.raw()));
    l.values.push_back(std::move(v));
  }
  return l;
}

double redis_client(const std::string& sock, const Loaded& l, double seconds, bool read_bytes) {
  redisContext* r = redisConnectUnix(sock.c_str());
  if (!r || r->err) return -1;
  std::vector<const char*> argv = {"MGET"};
  std::vector<size_t> lens = {4};
  for (const auto& k : l.keys) {
    argv.push_back(k.data());
    lens.push_back(k.size());
  }
  uint64_t blocks = 0, sink = 0;
  auto end = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                std::chrono::duration<double>(seconds));
  auto t0 = Clock::now();
  while (Clock::now() < end) {
    auto* rep = static_cast<redisReply*>(
        redisCommandArgv(r, static_cast<int>(argv.size()), argv.data(), lens.data()));
    if (!rep || rep->type != REDIS_REPLY_ARRAY || rep->elements != l.keys.size()) return -1;
    for (size_t i = 0; i < rep->elements; ++i) {
      if (rep->element[i]->len != l.values[i].size()) return -1;
      if (read_bytes) sink += touch(rep->element[i]->str, rep->element[i]->len);
    }
    blocks += rep->elements;
    freeReplyObject(rep);
  }
  g_sink = sink;
  redisFree(r);
  return blocks / secs(Clock::now() - t0);
}

double memcached_client(const std::string& sock, const Loaded& l, double seconds,
                        bool read_bytes) {
  memcached_st* m = memcached_create(nullptr);
  memcached_server_add_unix_socket(m, sock.c_str());
  memcached_behavior_set(m, MEMCACHED_BEHAVIOR_BINARY_PROTOCOL, 1);
  std::vector<const char*> keys;
  std::vector<size_t> lens;
  for (const auto& k : l.keys) {
    keys.push_back(k.data());
    lens.push_back(k.size());
  }
  uint64_t blocks = 0, sink = 0;
  auto end = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                std::chrono::duration<double>(seconds));
  auto t0 = Clock::now();
  while (Clock::now() < end) {
    if (memcached_mget(m, keys.data(), lens.data(), keys.size()) != MEMCACHED_SUCCESS) return -1;
    memcached_result_st* res;
    memcached_return_t rc;
    size_t got = 0;
    while ((res = memcached_fetch_result(m, nullptr, &rc)) != nullptr) {
      if (read_bytes) sink += touch(memcached_result_value(res), memcached_result_length(res));
      ++got;
      memcached_result_free(res);
    }
    if (got != keys.size()) return -1;
    blocks += got;
  }
  g_sink = sink;
  memcached_free(m);
  return blocks / secs(Clock::now() - t0);
}

nlohmann::json bench_compare(const Options& o, const Daemon& d, const std::vector<NodeId>& cut,
                             uint32_t block_bytes) {
  Loaded l = load_blocks(o.store, cut);
  const std::string rsock = o.work + "/redis.sock", msock = o.work + "/memcached.sock";
  pid_t redis = spawn({"/usr/bin/redis-server", "--port", "0", "--unixsocket", rsock,
                       "--unixsocketperm", "700", "--save", "", "--appendonly", "no",
                       "--dir", o.work, "--loglevel", "warning"},
                      o.work + "/redis.log");
  std::vector<std::string> mc = {"/usr/bin/memcached", "-s", msock, "-a", "0700", "-m", "4096",
                                 "-I", "4m", "-t", "2", "-U", "0"};
  if (::geteuid() == 0) mc.insert(mc.end(), {"-u", "root"});
  pid_t memc = spawn(mc, o.work + "/memcached.log");
  redisContext* r = nullptr;
  for (int i = 0; i < 500 && (!r || r->err); ++i) {
    if (r) redisFree(r);
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
    r = redisConnectUnix(rsock.c_str());
  }
  memcached_st* m = memcached_create(nullptr);
  memcached_server_add_unix_socket(m, msock.c_str());
  memcached_behavior_set(m, MEMCACHED_BEHAVIOR_BINARY_PROTOCOL, 1);
  bool loaded = r && !r->err;
  for (size_t i = 0; loaded && i < l.keys.size(); ++i) {
    auto* rep = static_cast<redisReply*>(redisCommand(r, "SET %b %b", l.keys[i].data(), l.keys[i].size(),
                                                      l.values[i].data(), l.values[i].size()));
    loaded = rep && rep->type == REDIS_REPLY_STATUS;
    if (rep) freeReplyObject(rep);
    memcached_return_t rc = MEMCACHED_FAILURE;
    for (int tries = 0; tries < 200; ++tries) {
      rc = memcached_set(m, l.keys[i].data(), l.keys[i].size(), l.values[i].data(),
                         l.values[i].size(), 0, 0);
      if (rc == MEMCACHED_SUCCESS) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    loaded = loaded && rc == MEMCACHED_SUCCESS;
  }
  if (r) redisFree(r);
  memcached_free(m);
  nlohmann::json rows = nlohmann::json::array();
  if (!loaded) {
    std::fprintf(stderr, "daemon_bench: could not load redis/memcached (see %s)\n", o.work.c_str());
  } else {
    std::printf("\n## D. The same %zu reconstructed blocks (%u B each) to the same client "
                "processes, %.0f s each\n\n",
                cut.size(), block_bytes, o.seconds);
    std::printf("| clients | voltreed views blocks/s | voltreed read blocks/s | redis blocks/s | "
                "memcached blocks/s | views/redis | views/memcached | read/redis | "
                "read/memcached |\n|---|---|---|---|---|---|---|---|---|\n");
    auto sum = [](const std::vector<double>& v) {
      double s = 0;
      for (double x : v) s += x < 0 ? NAN : x;
      return s;
    };
    for (int n : o.clients) {
      double vv = sum(run_clients(n, [&] {
        return voltreed_client(d.socket, o.store, cut, o.seconds, false, block_bytes);
      }));
      double vr = sum(run_clients(n, [&] {
        return voltreed_client(d.socket, o.store, cut, o.seconds, true, block_bytes);
      }));
      double rr = sum(run_clients(n, [&] { return redis_client(rsock, l, o.seconds, true); }));
      double mr = sum(run_clients(n, [&] { return memcached_client(msock, l, o.seconds, true); }));
      std::printf("| %d | %.0f | %.0f | %.0f | %.0f | %.1fx | %.1fx | %.1fx | %.1fx |\n", n, vv,
                  vr, rr, mr, vv / rr, vv / mr, vr / rr, vr / mr);
      std::fflush(stdout);
      rows.push_back({{"clients", n}, {"voltreed_views", vv}, {"voltreed_read", vr},
                      {"redis", rr}, {"memcached", mr}});
    }
    std::printf("\nviews: the lease's zero-copy views (what a renderer uploads from); read: "
                "every byte of every block read once by the client (redis and memcached "
                "clients read every byte too, after the copy into their buffers).\n"
                "target: >= 20x their block throughput\n");
  }
  stop(redis);
  stop(memc);
  return rows;
}

// ---- F -----------------------------------------------------------------------------

// F. Slot size classes: the blocks of --miss-store one daemon holds in --classes-mem, served
// alone and beside --beside (a store of another block size). Every node is acquired once, in
// batches of the connection's size, each released before the next: the cache ends full of
// the store's blocks, as many as its slots allow.
nlohmann::json bench_classes(const Options& o) {
  auto st = Store::Open(o.miss_store);
  if (!st.ok()) std::exit(1);
  const Layout& L = (*st)->layout();
  const std::vector<NodeId> all = all_nodes(L);
  const uint64_t bb = Reconstructor(**st).block_bytes();
  std::printf("\n## F. Slot size classes: blocks of %s (%llu bytes each) held in --mem %llu MiB\n\n",
              o.miss_store.c_str(), static_cast<unsigned long long>(bb),
              static_cast<unsigned long long>(o.classes_mem >> 20));
  std::printf("load average before: %s\n\n", loadavg().c_str());
  std::printf("| served | slot classes | blocks held | their MB | of --mem | vs alone |\n"
              "|---|---|---|---|---|---|\n");
  nlohmann::json rows = nlohmann::json::array();
  double alone = 0;
  for (int beside = 0; beside <= (o.beside.empty() ? 0 : 1); ++beside) {
    std::vector<std::string> args = {"--mem", std::to_string(o.classes_mem), "--disk", "0",
                                     "--workers", "2", "--no-prefetch", o.miss_store};
    if (beside) args.push_back(o.beside);
    Daemon d(o.voltreed, o.work, beside ? "classes-beside" : "classes-alone", args);
    auto c = client::Client::Connect(d.socket);
    if (!c.ok()) std::exit(1);
    auto src = client::DaemonBlockSource::Open(*c, o.miss_store);
    if (!src.ok()) std::exit(1);
    const size_t batch = std::max<size_t>((*src)->max_batch_blocks(), 1);
    for (size_t at = 0; at < all.size(); at += batch) {
      std::vector<NodeId> part(all.begin() + at, all.begin() + std::min(all.size(), at + batch));
      auto l = (*src)->acquire(part);
      if (!l.ok() || !(*l)->wait_all(std::chrono::seconds(600)).ok()) std::exit(1);
    }
    auto stats = (*c)->stats();
    if (!stats.ok()) std::exit(1);
    uint64_t held = 0, classes = 0;
    for (auto& [k, v] : *stats) {
      if (k == "resident_blocks") held = v;
      if (k == "slot_classes") classes = v;
    }
    if (!beside) alone = static_cast<double>(held);
    const double mb = static_cast<double>(held * bb) / 1e6;
    std::printf("| %s | %llu | %llu | %.1f | %.0f %% | %.2fx |\n",
                beside ? ("beside " + o.beside).c_str() : "alone",
                static_cast<unsigned long long>(classes), static_cast<unsigned long long>(held), mb,
                100.0 * static_cast<double>(held * bb) / static_cast<double>(o.classes_mem),
                alone > 0 ? static_cast<double>(held) / alone : 0.0);
    std::fflush(stdout);
    rows.push_back({{"beside", beside ? o.beside : ""}, {"blocks_held", held}, {"classes", classes}});
  }
  std::printf("\nload average after: %s\n", loadavg().c_str());
  return rows;
}

int run(int argc, char** argv) {
  Options o;
  std::string clients = "1,2,4,8", workers = "1,2";
  bool json = false;
  CLI::App app{"voltreed benchmarks: warm acquire latency, throughput with several clients, "
               "miss path per worker, and against redis-server and memcached."};
  app.add_option("--store", o.store, "store for A, B, D (>= --cut nodes)")->required();
  app.add_option("--miss-store", o.miss_store, "store for C (default --store)");
  app.add_option("--voltreed", o.voltreed, "the voltreed binary")->required();
  app.add_option("--work", o.work, "scratch folder for sockets and logs");
  app.add_option("--cut", o.cut, "blocks per cut (default 1000)");
  app.add_option("--iters", o.iters, "acquires for the latency table (default 3000)");
  app.add_option("--clients", clients, "client process counts (default 1,2,4,8)");
  app.add_option("--workers", workers, "worker counts for C (default 1,2)");
  app.add_option("--seconds", o.seconds, "seconds per throughput cell (default 2)");
  app.add_flag("!--no-compare", o.compare, "skip redis/memcached");
  app.add_flag("--miss-only", o.miss_only, "run table C (the miss path) only");
  app.add_option("--beside", o.beside,
                 "a store of another block size the daemons of C and F serve too (slot classes)");
  app.add_option("--classes-mem", o.classes_mem, "--mem of table F's daemons, bytes (default 64 MiB)");
  bool classes = false;
  app.add_flag("--classes", classes, "run table F (slot size classes) and then C only");
  app.add_flag("--json", json, "also print one JSON object at the end");
  CLI11_PARSE(app, argc, argv);
  if (classes) o.miss_only = true;
  auto parse_list = [](const std::string& s) {
    std::vector<int> v;
    std::stringstream in(s);
    for (std::string t; std::getline(in, t, ',');) v.push_back(std::stoi(t));
    return v;
  };
  o.clients = parse_list(clients);
  o.workers = parse_list(workers);
  if (o.miss_store.empty()) o.miss_store = o.store;
  std::filesystem::create_directories(o.work);
  ::signal(SIGPIPE, SIG_IGN);

  auto st = Store::Open(o.store);
  if (!st.ok()) {
    std::fprintf(stderr, "daemon_bench: %s\n", st.status().ToString().c_str());
    return 1;
  }
  const Layout L = (*st)->layout();
  const auto cut = the_cut(L, o.cut);
  const uint32_t block_bytes = static_cast<uint32_t>(Reconstructor(**st).block_bytes());
  st->reset();
  nlohmann::json out;
  if (!o.miss_only) {
    const uint64_t mem = std::max<uint64_t>(256ull << 20, uint64_t{block_bytes} * cut.size() * 4);
    Daemon d(o.voltreed, o.work, "warm",
             {"--mem", std::to_string(mem), "--disk", "0", "--no-prefetch", o.store});
    out["acquire"] = bench_acquire(o, d, cut);
    std::printf("\n## B. Throughput, %zu-block warm cut, %.0f s per cell\n\n", cut.size(), o.seconds);
    std::printf("| client processes | views blocks/s | views GB/s | read blocks/s | read GB/s |\n"
                "|---|---|---|---|---|\n");
    nlohmann::json rows = nlohmann::json::array();
    for (int n : o.clients) {
      auto v = run_clients(n, [&] {
        return voltreed_client(d.socket, o.store, cut, o.seconds, false, block_bytes);
      });
      auto r = run_clients(n, [&] {
        return voltreed_client(d.socket, o.store, cut, o.seconds, true, block_bytes);
      });
      double sv = 0, sr = 0;
      for (double x : v) sv += x;
      for (double x : r) sr += x;
      std::printf("| %d | %.0f | %.1f | %.0f | %.1f |\n", n, sv, sv * block_bytes / 1e9, sr,
                  sr * block_bytes / 1e9);
      std::fflush(stdout);
      rows.push_back({{"clients", n}, {"views", sv}, {"read", sr}});
    }
    out["throughput"] = rows;
    if (o.compare) out["compare"] = bench_compare(o, d, cut, block_bytes);
  }
  if (classes) out["classes"] = bench_classes(o);
  out["miss"] = bench_miss(o);
  if (json) std::printf("\n%s\n", out.dump().c_str());
  return 0;
}

}  // namespace
}  // namespace voltree::bench

int main(int argc, char** argv) { return voltree::bench::run(argc, argv); }
