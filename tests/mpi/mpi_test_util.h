// Running voltree-mpi under mpirun in tests: N ranks on this machine however many cores
// it has (--oversubscribe), shared memory between them (copied through the segment: no
// cross-process reads, which containers often forbid), llvmpipe on one thread per rank so
// that the ranks do not fight over the cores, and mpirun's root guard lifted (CI runs as root).
#pragma once

#include <string>

#include "render_test_util.h"

namespace voltree::mpi::testing {

using render::testing::RunResult;

// `mpirun -np N voltree-mpi ARGS`; `env`: assignments before the command.
RunResult run_mpi(int ranks, const std::string& args, const std::string& env = "");

}  // namespace voltree::mpi::testing
