#include "mpi/mpi_util.h"

#include <algorithm>
#include <chrono>
#include <thread>

#include "tools/command.h"

namespace voltree::mpi {

int rank() {
  int r = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &r);
  return r;
}

int ranks() {
  int n = 1;
  MPI_Comm_size(MPI_COMM_WORLD, &n);
  return n;
}

void wait_sleeping(MPI_Request* request) {
  for (int done = 0;;) {
    MPI_Test(request, &done, MPI_STATUS_IGNORE);
    if (done) return;
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
}

void barrier_sleeping() {
  MPI_Request r;
  MPI_Ibarrier(MPI_COMM_WORLD, &r);
  wait_sleeping(&r);
}

bool all_ok(bool ok) {
  int mine = ok ? 1 : 0, all = 0;
  MPI_Request r;
  MPI_Iallreduce(&mine, &all, 1, MPI_INT, MPI_MIN, MPI_COMM_WORLD, &r);
  wait_sleeping(&r);
  return all == 1;
}

Status agree(const Status& status) {
  // The lowest failing rank tells the others its message.
  int mine = status.ok() ? ranks() : rank(), first = 0;
  MPI_Request r;
  MPI_Iallreduce(&mine, &first, 1, MPI_INT, MPI_MIN, MPI_COMM_WORLD, &r);
  wait_sleeping(&r);
  if (first == ranks()) return Status::Ok();
  std::string message = first == rank() ? status.ToString() : std::string();
  uint64_t size = message.size();
  MPI_Ibcast(&size, 1, MPI_UINT64_T, first, MPI_COMM_WORLD, &r);
  wait_sleeping(&r);
  message.resize(size);
  MPI_Ibcast(message.data(), static_cast<int>(size), MPI_CHAR, first, MPI_COMM_WORLD, &r);
  wait_sleeping(&r);
  if (first == rank()) return status;
  return Status::Internal("rank " + std::to_string(first) + ": " + message);
}

int fail_on_rank0(const char* command, const Status& status) {
  if (rank() == 0) return tools::fail(command, status);
  return 1;
}

namespace {
template <typename T>
void broadcast_vector(std::vector<T>* values, MPI_Datatype type) {
  uint64_t n = values->size();
  MPI_Request r;
  MPI_Ibcast(&n, 1, MPI_UINT64_T, 0, MPI_COMM_WORLD, &r);
  wait_sleeping(&r);
  values->resize(n);
  // MPI counts are ints: in pieces of at most 2^30 values.
  for (uint64_t at = 0; at < n;) {
    const int count = static_cast<int>(std::min<uint64_t>(n - at, uint64_t{1} << 30));
    MPI_Ibcast(values->data() + at, count, type, 0, MPI_COMM_WORLD, &r);
    wait_sleeping(&r);
    at += static_cast<uint64_t>(count);
  }
}
}  // namespace

void broadcast(std::vector<uint64_t>* values) { broadcast_vector(values, MPI_UINT64_T); }
void broadcast(std::vector<double>* values) { broadcast_vector(values, MPI_DOUBLE); }

}  // namespace voltree::mpi
