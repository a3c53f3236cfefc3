// voltreed: the block cache daemon. See daemon/README.md.
#include <signal.h>
#include <sys/signalfd.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <cstdio>

#include <spdlog/sinks/basic_file_sink.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include "cli/cli.h"
#include "client/protocol.h"
#include "daemon/daemon.h"
#include "daemon/heap.h"
#include "storage/output_path.h"

namespace {

int fail(const std::string& what) {
  std::fprintf(stderr, "voltreed: %s\n", what.c_str());
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  using voltree::daemon::DaemonOptions;
  DaemonOptions o;
  std::string mem, disk, apron_cache, log_level = "info", log_file;
  bool no_prefault = false, no_prefetch = false;

  CLI::App app{
      "voltreed: owns the shared-memory cache of reconstructed blocks that voltree viewers "
      "read; spills to a disk tier, evicts the least frequently visited blocks, rebuilds "
      "missing ones with a worker pool."};
  app.add_option("stores", o.stores, "stores to serve (voltree import ... -o STORE)")
      ->required();
  app.add_option("--socket", o.socket_path,
                 std::string("Unix socket (default ") + voltree::client::wire::kDefaultSocketHelp + ")")
      ->check(voltree::cli::NonEmptyPath());
  app.add_option("--mem", mem, "RAM tier size, e.g. 512M, 4G (default: 1/8 of RAM)");
  app.add_option("--disk", disk, "disk tier size (default: 4x --mem; 0 turns it off)");
  app.add_option("--spill-dir", o.spill_dir,
                 "disk tier directory (default $XDG_CACHE_HOME/voltree/spill)");
  app.add_option("--apron-cache", apron_cache,
                 "per store: rebuilt interiors kept to assemble block aprons from (default 64M)");
  app.add_option("--workers", o.workers, "reconstruction threads (default, and 0: one per core)")
      ->check(CLI::Range(0, 256));
  app.add_option("--group", o.group,
                 "let this group's members connect (segment 0640, socket 0660)");
  app.add_option("--lfu-log-factor", o.lfu_log_factor,
                 "visits per LFU counter step grow by this factor (default 10)")
      ->check(CLI::Range(1, 256));
  app.add_option("--decay-seconds", o.decay_seconds,
                 "an unvisited block loses one LFU step per this many seconds (default 60)")
      ->check(CLI::Range(1, 86400 * 365));
  // Advanced, not in --help (daemon/README.md, Budgets); the tests set them small.
  app.add_option("--handshake-timeout-ms", o.handshake_timeout_ms,
                 "close a connection that sends no hello within this many ms (default 5000)")
      ->check(CLI::Range(1, 3600 * 1000))
      ->group("");
  app.add_option("--max-connections-per-uid", o.max_connections_per_uid,
                 "connections one uid may hold (default 192 of 256)")
      ->check(CLI::Range(1, 256))
      ->group("");
  std::string max_output;
  app.add_option("--max-output", max_output,
                 "replies queued for all connections together (default 64M)")
      ->group("");
  app.add_flag("--no-prefault", no_prefault,
               "do not pre-fault the segment and the rebuild buffers' heap");
  app.add_flag("--no-prefetch", no_prefetch, "do not prefetch from the visibility board");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off (default info)");
  app.add_option("--log", log_file, "log to this file as well as stderr");
  if (auto rc = voltree::cli::parse(app, argc, argv)) return *rc;
  o.prefault = !no_prefault;
  o.prefetch = !no_prefetch;
  using voltree::cli::size_option;
  if (!mem.empty() && !size_option(app, "--mem", mem, &o.mem_bytes)) return 2;
  // 0 is the unset value: a --mem 0 took 1/8 of RAM (and pre-faulted it), where --disk 0
  // turns the disk tier off.
  if (!mem.empty() && o.mem_bytes == 0)
    return voltree::cli::usage_error(app, "--mem 0: the RAM tier cannot be turned off (leave --mem out for 1/8 of RAM)");
  if (o.mem_bytes == 0) o.mem_bytes = voltree::daemon::default_mem_bytes();
  if (!apron_cache.empty() && !size_option(app, "--apron-cache", apron_cache, &o.apron_cache_bytes)) {
    return 2;
  }
  if (!max_output.empty() && !size_option(app, "--max-output", max_output, &o.max_output_total_bytes)) {
    return 2;
  }
  o.disk_required = !disk.empty() || app.count("--spill-dir") > 0;
  if (disk.empty()) {
    o.disk_bytes = 4 * o.mem_bytes;
  } else if (!size_option(app, "--disk", disk, &o.disk_bytes)) {
    return 2;
  }
  // The disk tier writes its file into --spill-dir: never into a store it serves.
  if (o.disk_bytes > 0 && !o.spill_dir.empty()) {
    if (voltree::Status st = voltree::check_folder_outside_inputs(o.stores, o.spill_dir, "--spill-dir"); !st.ok())
      return voltree::cli::usage_error(app, st.message());
  }
  const auto level = spdlog::level::from_str(log_level);
  if (level == spdlog::level::off && log_level != "off") {
    return voltree::cli::usage_error(
        app, "--log-level: expected trace, debug, info, warn, error or off, got '" + log_level + "'");
  }

  std::vector<spdlog::sink_ptr> sinks;
  sinks.push_back(std::make_shared<spdlog::sinks::stderr_color_sink_mt>());
  if (!log_file.empty()) {
    try {
      sinks.push_back(std::make_shared<spdlog::sinks::basic_file_sink_mt>(log_file));
    } catch (const spdlog::spdlog_ex& e) {
      return fail(std::string("--log: ") + e.what());
    }
  }
  auto logger = std::make_shared<spdlog::logger>("voltreed", sinks.begin(), sinks.end());
  logger->set_level(level);
  // Every line reaches the file at once: a log read while the daemon runs, or after a
  // kill -9, holds everything up to that moment.
  logger->flush_on(spdlog::level::trace);
  logger->set_pattern("%Y-%m-%d %H:%M:%S.%e voltreed[%P] %l: %v");
  spdlog::set_default_logger(logger);

  // Signals go to a signalfd the request loop watches; block them before any thread starts.
  sigset_t mask;
  sigemptyset(&mask);
  sigaddset(&mask, SIGTERM);
  sigaddset(&mask, SIGINT);
  sigaddset(&mask, SIGHUP);
  pthread_sigmask(SIG_BLOCK, &mask, nullptr);
  signal(SIGPIPE, SIG_IGN);
  int sfd = signalfd(-1, &mask, SFD_CLOEXEC | SFD_NONBLOCK);
  if (sfd < 0) return fail("signalfd failed");

  // A socket another program listens on is refused before the heap is pre-faulted (seconds
  // for a large apron cache), not after.
  if (voltree::Status free = voltree::daemon::check_socket_free(o.socket_path); !free.ok()) {
    spdlog::error("{}", free.ToString());
    return 1;
  }
  // Before any thread: the heap the workers' rebuild buffers come from (daemon/heap.h),
  // pre-faulted as much as one store's apron cache and half again (the buffers the cache
  // keeps for reuse beside its entries: with 1x a cold noise 512^3 still took 1,194
  // faults, with 1.5x 278).
  const uint64_t heap_bytes = o.prefault ? o.apron_cache_bytes * 3 / 2 : 0;
  const double heap_s = voltree::daemon::prepare_heap(heap_bytes);
  if (o.prefault) {
    spdlog::info("heap: {} MiB pre-faulted in {:.2f} s", heap_bytes >> 20, heap_s);
  }
  auto d = voltree::daemon::Daemon::Start(o);
  if (!d.ok()) {
    spdlog::error("{}", d.status().ToString());
    return 1;
  }
  voltree::Status s = d.value()->run(sfd);
  d.value().reset();  // clean shutdown: socket removed, disk tier flushed, segment unlinked
  spdlog::info("stopped");
  ::close(sfd);
  if (!s.ok()) {
    spdlog::error("{}", s.ToString());
    return 1;
  }
  return 0;
}
