// voltree-mpi import: the import as a task farm over MPI ranks (storage/import_parts.h),
// restartable. The scratch folder OUT.mpi/ is the journal:
//
//   plan.json         what is being built (input, dims, type, block, options, the tasks);
//                     a restart with another plan is refused
//   input.bricks      the input's leaf voxels regrouped by subtree (brick i: subtree i's
//                     region, x fastest), so that a subtree task reads its region and halo
//                     without reading whole planes of the input
//   slab-NNNNNN       stage 1, one per slab of planes: the slab copied into the bricks, and
//                     its statistics (min, max, non-finite voxels, 16-bit histogram)
//   shard-NNNNNN      stage 2, one per subtree: its coded nodes and its root's voxels,
//                     checksummed; an immutable shard
//
// Each file is written under NAME.partial and renamed when complete, so a file that exists
// is a finished task: a killed run, started again with the same command, redoes only the
// tasks whose file is missing (and any shard that fails its checksum). Started on another
// number of ranks it keeps the first run's tasks (unless --min-tasks names others: refused). Rank 0 then merges
// the shards into one store (ImportAssembler: the top levels are built there) and removes
// the scratch folder. Tasks are handed out first come, first served (an atomic counter in
// an MPI window), so ranks that draw empty subtrees take more.
//
// Testing only: VOLTREE_MPI_KILL_AFTER=RANK:K makes rank RANK kill itself (SIGKILL) once it
// has finished K subtree tasks, to test the restart.
#pragma once

#include <cstdint>
#include <string>

#include "storage/import.h"
#include "storage/volume_reader.h"

namespace voltree::mpi {

struct FarmOptions {
  std::string input;              // as given (recorded in the store as its source)
  RawOptions raw;                 // how to open it (raw dims and type, spacing, ...)
  bool synth = false;             // input is synth:KIND:WxHxD (raw.dims/dtype unused)
  uint64_t seed = 1;
  ImportOptions import;           // block, quantisation, zstd level, overwrite, source_name
  int64_t min_tasks = 0;          // subtrees at least (0: 4 per rank)
};

struct FarmReport {
  ImportReport import;            // rank 0's
  int split_level = 0;
  int64_t slabs = 0, subtrees = 0;
  int64_t slabs_done_before = 0, subtrees_done_before = 0;  // found finished at the start
  int64_t slabs_mine = 0, subtrees_mine = 0;                // done by this rank in this run
  double stage_seconds = 0, code_seconds = 0, merge_seconds = 0;  // wall, per stage
};

// A collective: every rank calls it with the same options. Errors agree on every rank.
Status run_import_farm(const FarmOptions& options, const std::string& out, FarmReport* report);

}  // namespace voltree::mpi
