// voltree: the command line. `voltree help` lists the sub-commands.
#include <algorithm>
#include <cstdio>
#include <cstring>
#include <exception>
#include <string>

#include "cli/cli.h"
#include "storage/interrupt_cleanup.h"
#include "tools/command.h"

namespace {
void usage(FILE* f) {
  auto cmds = voltree::tools::commands();
  std::sort(cmds.begin(), cmds.end(),
            [](const auto& a, const auto& b) { return std::strcmp(a.name, b.name) < 0; });
  std::fprintf(f,
               "voltree: explore huge volumes with image-based level of detail\n\n"
               "usage: voltree COMMAND [options]   (voltree COMMAND --help for its options)\n\n"
               "commands:\n");
  for (const auto& c : cmds) std::fprintf(f, "  %-10s %s\n", c.name, c.summary);
}
}  // namespace

int main(int argc, char** argv) {
  // A command interrupted (Ctrl-C, SIGTERM) leaves no scratch output behind.
  voltree::install_interrupt_cleanup();
  // `voltree help COMMAND` is `voltree COMMAND --help`.
  std::string help_flag = "--help";
  if (argc == 3 && !std::strcmp(argv[1], "help")) {
    bool known = false;
    for (const auto& c : voltree::tools::commands()) known = known || !std::strcmp(c.name, argv[2]);
    if (!known) {
      std::fprintf(stderr, "voltree: unknown command '%s'\n\n", argv[2]);
      usage(stderr);
      return 2;
    }
    argv[1] = argv[2];
    argv[2] = help_flag.data();
  }
  if (argc < 2 || !std::strcmp(argv[1], "help") || !std::strcmp(argv[1], "--help") ||
      !std::strcmp(argv[1], "-h")) {
    usage(stdout);
    return argc < 2 ? 2 : 0;
  }
  if (!std::strcmp(argv[1], "--version")) {
    std::printf("voltree %s\n", voltree::cli::version());
    return 0;
  }
  for (const auto& c : voltree::tools::commands()) {
    if (!std::strcmp(c.name, argv[1])) {
      std::string name = std::string("voltree ") + c.name;
      argv[1] = name.data();
      // The last guard of "exceptions never cross a module boundary": whatever a command
      // let through (a JSON type error on odd input, bad_alloc) is one line and exit 1,
      // never an abort.
      try {
        return c.run(argc - 1, argv + 1);
      } catch (const std::exception& e) {
        return voltree::tools::fail(c.name, voltree::Status::Internal(std::string("unexpected error: ") + e.what()));
      } catch (...) {
        return voltree::tools::fail(c.name, voltree::Status::Internal("unexpected error"));
      }
    }
  }
  std::fprintf(stderr, "voltree: unknown command '%s'\n\n", argv[1]);
  usage(stderr);
  return 2;
}
