// The sub-command registry of the `voltree` binary. Each tools/cmd_*.cc defines one
// command with VOLTREE_COMMAND; main.cc dispatches on argv[1].
//
// Exit codes of every command: 0 success, 1 failure (one clear line on stderr), 2 usage.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "storage/status.h"

namespace voltree::tools {

struct Command {
  const char* name;
  const char* summary;
  int (*run)(int argc, char** argv);  // argv[0] is "voltree NAME"
};

bool register_command(const Command& c);
const std::vector<Command>& commands();

// Prints "voltree NAME: <status>" to stderr and returns 1.
int fail(const char* command, const Status& s);

// True when stderr is a terminal (progress bars only then).
bool stderr_is_tty();

// A store against its raw volume, raw / stored: "2.40x smaller", or "1.54x larger" where
// the store is the larger (a tiny volume: the tables and the container's fixed costs).
std::string size_ratio_text(double raw_over_stored);

// `--time T`, for every command that reads a store: step T of a time series
// (storage/series.h). After parsing, apply_time turns the STORE argument into the step's
// store; it returns the exit code (1, with the message) when that fails.
}  // namespace voltree::tools
namespace CLI {
class App;
}
namespace voltree::tools {
void add_time_option(CLI::App& app, int* time);
std::optional<int> apply_time(const char* command, std::string* store, int time);

}  // namespace voltree::tools

#define VOLTREE_COMMAND(name, summary, fn) \
  static const bool kRegistered_##fn = ::voltree::tools::register_command({name, summary, fn})
