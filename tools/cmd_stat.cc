// voltree stat: the running daemon's counters.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <nlohmann/json.hpp>

#include "cli/cli.h"
#include "client/client.h"
#include "client/protocol.h"
#include "tools/command.h"

namespace voltree::tools {
namespace {

int run_stat(int argc, char** argv) {
  CLI::App app{"Print the counters of the running voltreed (resident and pinned blocks, hits, "
               "misses, evictions, spills, clients, ...)."};
  app.name(argv[0]);
  std::string socket;
  bool json = false;
  app.add_option("--socket", socket, std::string("the daemon's socket (default ") + client::wire::kDefaultSocketHelp + ")")
      ->check(cli::NonEmptyPath());
  app.add_flag("--json", json, "print one JSON object");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  auto c = client::Client::Connect(socket, std::chrono::milliseconds(3000));
  if (!c.ok()) return fail("stat", c.status());
  auto st = (*c)->stats();
  if (!st.ok()) return fail("stat", st.status());
  if (json) {
    nlohmann::json j;
    j["socket"] = (*c)->socket_path();
    j["daemon_pid"] = (*c)->daemon_pid();
    for (const auto& [name, value] : *st) j[name] = value;
    std::printf("%s\n", j.dump().c_str());
    return 0;
  }
  std::printf("voltreed pid %u on %s\n", (*c)->daemon_pid(), (*c)->socket_path().c_str());
  // The slot size classes the daemon has (slot_classes), not the table's unused rows.
  uint64_t classes = client::wire::kMaxSlotClasses;
  for (const auto& [name, value] : *st) {
    if (name == "slot_classes") classes = value;
  }
  for (const auto& [name, value] : *st) {
    unsigned k = 0;
    if (std::sscanf(name.c_str(), "class%u_", &k) == 1 && k >= classes) continue;
    std::printf("  %-22s %llu\n", name.c_str(), static_cast<unsigned long long>(value));
  }
  return 0;
}

}  // namespace
VOLTREE_COMMAND("stat", "counters of the running daemon (voltreed)", run_stat);
}  // namespace voltree::tools
