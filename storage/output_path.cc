#include "storage/output_path.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <climits>
#include <cstdlib>
#include <cstring>
#include <filesystem>

namespace voltree {
namespace {

const char* kind_of(mode_t m) {
  if (S_ISDIR(m)) return "a directory";
  if (S_ISLNK(m)) return "a symbolic link";
  if (S_ISCHR(m)) return "a character device";
  if (S_ISBLK(m)) return "a block device";
  if (S_ISFIFO(m)) return "a FIFO";
  if (S_ISSOCK(m)) return "a socket";
  return "not a regular file";
}

// realpath, or "" when the path does not resolve.
std::string real(const std::string& p) {
  char buf[PATH_MAX];
  return ::realpath(p.c_str(), buf) ? std::string(buf) : std::string();
}

}  // namespace

Status check_output_file(const std::string& path, const std::string& what) {
  struct stat st;
  if (::lstat(path.c_str(), &st) != 0) return Status::Ok();  // nothing there
  if (S_ISREG(st.st_mode)) return Status::Ok();
  return Status::InvalidArgument(what + " " + path + " exists and is " + kind_of(st.st_mode) +
                                 "; refusing to replace it (only a regular file is replaced)");
}

bool same_or_inside(const std::string& path, const std::string& other) {
  struct stat o;
  if (::stat(other.c_str(), &o) != 0) return false;
  const std::string r = real(path);
  if (r.empty()) return false;
  // Walk up from the resolved path: each ancestor (the file itself first) against `other`.
  for (std::filesystem::path p(r);; p = p.parent_path()) {
    struct stat s;
    if (::stat(p.c_str(), &s) == 0 && s.st_dev == o.st_dev && s.st_ino == o.st_ino) return true;
    if (p == p.root_path() || p.empty()) return false;
  }
}

Status check_not_an_input(const std::vector<std::string>& inputs, const std::string& output) {
  for (const std::string& in : inputs) {
    if (in.empty()) continue;
    if (same_or_inside(in, output))
      return Status::InvalidArgument("the output " + output + " is (or holds) the input " + in +
                                     "; refusing to overwrite the input");
    struct stat s;
    if (::stat(in.c_str(), &s) == 0 && S_ISDIR(s.st_mode)) {
      // The output does not exist yet: its directory must not be inside the input either.
      std::filesystem::path parent = std::filesystem::path(output).parent_path();
      if (parent.empty()) parent = ".";
      if (same_or_inside(output, in) || same_or_inside(parent.string(), in))
        return Status::InvalidArgument("the output " + output + " lies inside the input " + in +
                                       "; refusing to write into it");
    }
  }
  return Status::Ok();
}

Status check_folder_outside_inputs(const std::vector<std::string>& inputs, const std::string& dir,
                                   const std::string& what) {
  std::error_code ec;
  std::filesystem::path p = std::filesystem::absolute(dir.empty() ? "." : dir, ec);
  if (ec) return Status::Ok();  // nothing to compare: creating it will say what is wrong
  while (!std::filesystem::exists(p, ec) && p != p.parent_path()) p = p.parent_path();
  // Nor into any store (not only the inputs): new files there are not the store's, and a
  // store's folder is replaced whole by import --force.
  for (std::filesystem::path q = p; !q.empty(); q = q.parent_path()) {
    if (std::filesystem::exists(q / "data.mdb", ec))
      return Status::InvalidArgument(what + " " + dir + " is or lies inside the voltree store " + q.string() +
                                     "; choose a folder of its own");
    if (q == q.parent_path()) break;
  }
  for (const std::string& in : inputs) {
    struct stat s;
    if (in.empty() || ::stat(in.c_str(), &s) != 0 || !S_ISDIR(s.st_mode)) continue;  // a file input: not a folder's
    if (same_or_inside(p.string(), in))
      return Status::InvalidArgument(what + " " + dir + " is or lies inside the input " + in +
                                     "; refusing to write into it");
  }
  return Status::Ok();
}

Status check_output_path(const std::string& output, const std::vector<std::string>& inputs) {
  RETURN_IF_ERROR(check_output_file(output, "--output"));
  return check_not_an_input(inputs, output);
}

Status remove_stale_partial_file(const std::string& partial) {
  struct stat st;
  if (::lstat(partial.c_str(), &st) != 0) return Status::Ok();
  if (!S_ISREG(st.st_mode))
    return Status::InvalidArgument(partial + " exists and is " + std::string(kind_of(st.st_mode)) +
                                   "; it is the scratch name of this output, move it away");
  if (::unlink(partial.c_str()) != 0)
    return Status::IoError(partial + ": cannot remove a stale partial file: " + std::strerror(errno));
  return Status::Ok();
}

Result<int> create_exclusive(const std::string& path) {
  int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0644);
  if (fd < 0) return Status::IoError(path + ": cannot create: " + std::strerror(errno));
  return fd;
}

Status fsync_parent_dir(const std::string& path) {
  std::filesystem::path parent = std::filesystem::path(path).parent_path();
  if (parent.empty()) parent = ".";
  int fd = ::open(parent.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return Status::IoError(parent.string() + ": cannot open to sync: " + std::strerror(errno));
  int rc = ::fsync(fd);
  int e = errno;
  ::close(fd);
  if (rc != 0) return Status::IoError(parent.string() + ": fsync failed: " + std::strerror(e));
  return Status::Ok();
}

Status write_all(int fd, const void* p, size_t n, const std::string& path) {
  const char* c = static_cast<const char*>(p);
  while (n > 0) {
    const ssize_t w = ::write(fd, c, n);
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) return Status::IoError(path + ": write failed: " + std::strerror(errno));
    c += w;
    n -= static_cast<size_t>(w);
  }
  return Status::Ok();
}

Status read_all(int fd, void* p, size_t n, off_t at, const std::string& path) {
  char* c = static_cast<char*>(p);
  while (n > 0) {
    const ssize_t r = ::pread(fd, c, n, at);
    if (r < 0 && errno == EINTR) continue;
    if (r < 0) return Status::IoError(path + ": read failed: " + std::strerror(errno));
    if (r == 0) return Status::Corruption(path + ": shorter than its header says");
    c += r;
    at += r;
    n -= static_cast<size_t>(r);
  }
  return Status::Ok();
}

ScopedFd::~ScopedFd() {
  if (fd >= 0) ::close(fd);
}

}  // namespace voltree
