#include "mpi_test_util.h"

#include <sys/wait.h>

#include <cstdlib>
#include <fstream>
#include <sstream>

namespace voltree::mpi::testing {

RunResult run_mpi(int ranks, const std::string& args, const std::string& env) {
  render::testing::TempDir tmp;
  const std::string out = tmp.path + "/out", err = tmp.path + "/err";
  const std::string cmd = "OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 LP_NUM_THREADS=1 " + env +
                          " " + MPIEXEC + " --oversubscribe --bind-to none --mca btl self,vader --mca btl_vader_single_copy_mechanism none"
                          " -x LP_NUM_THREADS" +
                          " -np " + std::to_string(ranks) + " " + VOLTREE_BIN_DIR + "/mpi/voltree-mpi " + args +
                          " >" + out + " 2>" + err + " </dev/null";
  RunResult r;
  const int status = std::system(cmd.c_str());
  r.code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  auto slurp = [](const std::string& path) {
    std::ifstream f(path);
    std::stringstream s;
    s << f.rdbuf();
    return s.str();
  };
  r.out = slurp(out);
  r.err = slurp(err);
  return r;
}

}  // namespace voltree::mpi::testing
