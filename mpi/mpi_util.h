// What every voltree-mpi command does with MPI: the rank, agreement on failure, and waits
// that sleep. OpenMPI's blocking calls spin on the CPU while they wait; on a node with more
// ranks than cores (and in the CPU-time accounting of the benchmarks) a rank waiting for
// another must give its core away, so every wait here is a non-blocking call tested every
// millisecond.
#pragma once

#include <mpi.h>

#include <cstdint>
#include <string>
#include <vector>

#include "storage/status.h"

namespace voltree::mpi {

int rank();
int ranks();

// Waits for `request`, sleeping between tests.
void wait_sleeping(MPI_Request* request);
void barrier_sleeping();

// Whether `ok` holds on every rank (a collective: every rank calls it at the same point,
// so that a failure on one rank stops all of them instead of leaving them in the next
// collective call).
bool all_ok(bool ok);
// The same for a Status: the first failing rank's message on every rank (Internal naming
// the rank), or Ok.
Status agree(const Status& status);

// A failure every rank agreed on (agree()): its line on stderr from rank 0 alone, and 1.
int fail_on_rank0(const char* command, const Status& status);

// Rank 0's vector on every rank.
void broadcast(std::vector<uint64_t>* values);
void broadcast(std::vector<double>* values);

}  // namespace voltree::mpi
