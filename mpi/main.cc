// voltree-mpi: the commands of voltree that run on many MPI ranks (`mpirun -np N voltree-mpi
// COMMAND ...`): `render` (sort-last, IceT) and `import` (a task farm over subtrees). Every
// rank parses the same arguments; only rank 0 prints on stdout.
#include <mpi.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <exception>
#include <string>

#include "cli/cli.h"
#include "mpi/mpi_util.h"
#include "storage/leak_check.h"
#include "tools/command.h"

namespace {

void usage(FILE* f) {
  auto cmds = voltree::tools::commands();
  std::sort(cmds.begin(), cmds.end(), [](const auto& a, const auto& b) { return std::strcmp(a.name, b.name) < 0; });
  std::fprintf(f,
               "voltree-mpi: voltree's import and render on MPI ranks\n\n"
               "usage: mpirun -np N voltree-mpi COMMAND [options]   (voltree-mpi COMMAND --help)\n\n"
               "commands:\n");
  for (const auto& c : cmds) std::fprintf(f, "  %-10s %s\n", c.name, c.summary);
}

int dispatch(int argc, char** argv) {
  if (argc < 2 || !std::strcmp(argv[1], "help") || !std::strcmp(argv[1], "--help") || !std::strcmp(argv[1], "-h")) {
    usage(stdout);
    return argc < 2 ? 2 : 0;
  }
  if (!std::strcmp(argv[1], "--version")) {
    std::printf("voltree-mpi %s\n", voltree::cli::version());
    return 0;
  }
  for (const auto& c : voltree::tools::commands()) {
    if (std::strcmp(c.name, argv[1]) != 0) continue;
    std::string name = std::string("voltree-mpi ") + c.name;
    argv[1] = name.data();
    try {
      return c.run(argc - 1, argv + 1);
    } catch (const std::exception& e) {
      // One rank alone cannot leave: the others may wait in a collective for it. Every
      // rank is stopped.
      voltree::tools::fail(c.name, voltree::Status::Internal(std::string("unexpected error: ") + e.what()));
      MPI_Abort(MPI_COMM_WORLD, 1);
      return 1;
    }
  }
  std::fprintf(stderr, "voltree-mpi: unknown command '%s'\n\n", argv[1]);
  usage(stderr);
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  {
    voltree::UncheckedForLeaks openmpi;  // MPI_Init and MPI_Finalize keep allocations to exit
    MPI_Init(&argc, &argv);
  }
  // One copy of the output: every rank runs the same command with the same arguments.
  if (voltree::mpi::rank() != 0 && std::freopen("/dev/null", "w", stdout) == nullptr) return 1;
  const int rc = dispatch(argc, argv);
  // A command that failed on one rank failed on all (mpi_util.h agree), so every rank gets
  // here; the exit code is rank 0's.
  {
    voltree::UncheckedForLeaks openmpi;
    MPI_Finalize();
  }
  return rc;
}
