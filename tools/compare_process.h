// Child processes for `voltree compare`: it composes the same `voltree render` and
// `voltree diff` commands that users run, so what it measures is what they get.
#pragma once

#include <string>
#include <vector>

#include "storage/status.h"

namespace voltree::tools {

struct ProcessResult {
  int exit_code = -1;  // -1: killed by a signal
  std::string out;     // everything the child wrote on stdout
  std::string err;     // everything it wrote on stderr
  double wall_ms = 0;  // from fork to exit, as the parent saw it
};

// Runs `argv[0] argv[1..]` (argv[0] a path; no shell, no PATH search) with stdin from
// /dev/null, and collects stdout and stderr in full. Returns an error only when the child
// could not be started or waited for; a child that fails is reported by exit_code.
// Thread-safety: may be called from one thread at a time (it forks).
Result<ProcessResult> run_process(const std::vector<std::string>& argv);

// The path of the running executable (/proc/self/exe), to run sibling sub-commands.
Result<std::string> self_executable();

}  // namespace voltree::tools
