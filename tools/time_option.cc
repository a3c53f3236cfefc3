// --time T: a time series' step as the store a command reads (tools/command.h).
#include <CLI/CLI.hpp>
#include <limits>

#include "storage/series.h"
#include "tools/command.h"

namespace voltree::tools {

void add_time_option(CLI::App& app, int* time) {
  // Not CLI::NonNegativeNumber: its message for -1 prints DBL_MAX in full (309 digits).
  app.add_option("--time", *time, "time step T of a time series (voltree import of a 4-D volume)")
      ->check(CLI::Range(0, std::numeric_limits<int>::max(), "NONNEGATIVE"));
}

std::optional<int> apply_time(const char* command, std::string* store, int time) {
  auto step = resolve_step(*store, time < 0 ? std::nullopt : std::optional<int>(time));
  if (!step.ok()) return fail(command, step.status());
  *store = *step;
  return std::nullopt;
}

}  // namespace voltree::tools
