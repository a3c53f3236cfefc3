// What every command that writes a file or a store checks first, so that no command
// replaces something it did not make: the output may only replace a regular file (or, for
// import --force, a voltree store), never a directory, a device (/dev/null), a symlink or
// FIFO, and never one of the command's own inputs. Outputs are written to OUT.partial and
// renamed into place; fsync_parent_dir makes the rename durable.
#pragma once

#include <sys/types.h>

#include <cstddef>
#include <string>
#include <vector>

#include "storage/status.h"

namespace voltree {

// Ok when `path` does not exist or is a regular file (lstat: a symlink is refused, since
// renaming over it would drop the link, and writing through it would change another file).
// InvalidArgument otherwise, naming what is there. `what` names the option ("--output").
Status check_output_file(const std::string& path, const std::string& what);

// True when `path` and `other` exist and are the same file (st_dev and st_ino), or `path`
// lies inside the directory `other` (at any depth, through symlinks: realpath).
bool same_or_inside(const std::string& path, const std::string& other);

// InvalidArgument when any of `inputs` is `output`, or lies inside it (a directory), or
// when `output` lies inside an input that is a directory (a store exported into itself).
Status check_not_an_input(const std::vector<std::string>& inputs, const std::string& output);

// Both of the above for a file `output` (an option's, e.g. an image) that a command
// writes after reading `inputs`; the message names the option as --output.
Status check_output_path(const std::string& output, const std::vector<std::string>& inputs);

// InvalidArgument when the folder `dir` a command writes new files into (created if missing)
// is one of `inputs` or would lie inside an input that is a directory (a store), or is or
// lies inside any voltree store (a folder holding data.mdb): the first existing ancestor of
// `dir` is what is compared. `what` names the option.
Status check_folder_outside_inputs(const std::vector<std::string>& inputs, const std::string& dir,
                                   const std::string& what);

// Removes a stale scratch file (OUT.partial left by a killed command) if it is a regular
// file; refuses anything else there. Ok when nothing is there.
Status remove_stale_partial_file(const std::string& partial);

// Creates `path` for writing: O_CREAT | O_EXCL | O_NOFOLLOW (it must not exist: call
// remove_stale_partial_file first), mode 0644. Returns the fd.
Result<int> create_exclusive(const std::string& path);

// fsync of the directory holding `path`, so that a rename into it survives a crash.
Status fsync_parent_dir(const std::string& path);

// All n bytes to `fd` (write, EINTR retried); IoError naming `path` otherwise.
Status write_all(int fd, const void* p, size_t n, const std::string& path);
// All n bytes from `fd` at offset `at` (pread); Corruption naming `path` when the file ends
// first (a derived file shorter than its header says), IoError on a failed read.
Status read_all(int fd, void* p, size_t n, off_t at, const std::string& path);

// A file descriptor closed when it goes out of scope (-1: none).
struct ScopedFd {
  int fd = -1;
  ScopedFd() = default;
  explicit ScopedFd(int f) : fd(f) {}
  ScopedFd(const ScopedFd&) = delete;
  ScopedFd& operator=(const ScopedFd&) = delete;
  ~ScopedFd();
};

}  // namespace voltree
