#include "mpi_test_util.h"

namespace voltree::mpi::testing {

RunResult run_mpi(int ranks, const std::string& args, const std::string& env) {
  return render::testing::run_shell(
      "OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 LP_NUM_THREADS=1 " + env + " " + MPIEXEC +
      " --oversubscribe --bind-to none --mca btl self,vader --mca btl_vader_single_copy_mechanism none"
      " -x LP_NUM_THREADS -np " +
      std::to_string(ranks) + " " + VOLTREE_BIN_DIR + "/mpi/voltree-mpi " + args);
}

}  // namespace voltree::mpi::testing
