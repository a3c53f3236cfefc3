#include "storage/secure_dir.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <vector>

namespace voltree {

namespace {

std::string octal_mode(mode_t m) {
  char buf[8];
  std::snprintf(buf, sizeof(buf), "%04o", static_cast<unsigned>(m & 07777));
  return buf;
}

// An ancestor that others may write to, and that is not sticky, lets them rename the
// directory below it away and put their own in its place.
Status check_ancestors(const std::filesystem::path& dir, const std::string& what,
                       const std::string& fix) {
  for (std::filesystem::path p = dir.parent_path(); !p.empty(); p = p.parent_path()) {
    struct stat st;
    if (::stat(p.c_str(), &st) == 0 && (st.st_mode & S_IWOTH) && !(st.st_mode & S_ISVTX)) {
      return Status::IoError(what + " " + dir.string() + " is inside " + p.string() +
                             ", which every user may write to (mode " +
                             octal_mode(st.st_mode) + ", not sticky); " + fix);
    }
    if (p == p.parent_path()) break;
  }
  return Status::Ok();
}

}  // namespace

bool trusted_uid(uid_t uid) { return uid == ::geteuid() || uid == 0; }

namespace {

// A directory of another user that only its owner and its group can enter (no permission
// for others at all), where we are in that group: how --group shares a daemon. A user can
// give a directory only a group they belong to, so its owner is one of the group.
bool group_shared_with_me(const struct stat& st) {
  if ((st.st_mode & 0007) != 0) return false;
  if (st.st_gid == ::getegid()) return true;
  const int n = ::getgroups(0, nullptr);
  if (n <= 0) return false;
  std::vector<gid_t> groups(static_cast<size_t>(n));
  const int got = ::getgroups(n, groups.data());
  for (int i = 0; i < got; ++i) {
    if (groups[static_cast<size_t>(i)] == st.st_gid) return true;
  }
  return false;
}

// open_private_dir's check; with any_owner, a directory of another user passes too when it
// is shared with our group only (group_shared_with_me), and *owner tells who that is.
Result<int> open_checked_dir(const std::string& dir, const std::string& what,
                             const std::string& fix, bool any_owner, uid_t* owner) {
  std::error_code ec;
  const std::filesystem::path abs = std::filesystem::absolute(dir, ec).lexically_normal();
  const std::string name = ec ? dir : abs.string();
  struct stat lst;
  if (::lstat(name.c_str(), &lst) != 0) {
    if (errno == ENOENT) return Status::NotFound(what + " " + name + " does not exist");
    return Status::IoError(what + " " + name + ": " + std::strerror(errno));
  }
  if (S_ISLNK(lst.st_mode)) {
    return Status::IoError(what + " " + name + " is a symbolic link (owner uid " +
                           std::to_string(lst.st_uid) + "); refusing to follow it: " + fix);
  }
  int fd = ::open(name.c_str(), O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC);
  if (fd < 0) {
    return Status::IoError(what + " " + name + ": " + std::strerror(errno) + "; " + fix);
  }
  struct stat st;
  Status bad;
  if (::fstat(fd, &st) != 0) {
    bad = Status::IoError(what + " " + name + ": " + std::strerror(errno));
  } else if (!trusted_uid(st.st_uid) && !(any_owner && group_shared_with_me(st))) {
    bad = Status::IoError(what + " " + name + " belongs to uid " + std::to_string(st.st_uid) +
                          ", not to you (uid " + std::to_string(::geteuid()) +
                          ") or root: another user may have planted it; " + fix);
  } else if (st.st_mode & (S_IWGRP | S_IWOTH)) {
    bad = Status::IoError(what + " " + name + " is writable by " +
                          ((st.st_mode & S_IWOTH) ? "every user" : "its group") + " (mode " +
                          octal_mode(st.st_mode) + "): run chmod go-w " + name + ", or " + fix);
  } else {
    bad = check_ancestors(abs, what, fix);
  }
  if (!bad.ok()) {
    ::close(fd);
    return bad;
  }
  if (owner) *owner = st.st_uid;
  return fd;
}

}  // namespace

Result<int> open_private_dir(const std::string& dir, const std::string& what,
                             const std::string& fix) {
  return open_checked_dir(dir, what, fix, false, nullptr);
}

Status check_private_dir(const std::string& dir, const std::string& what,
                         const std::string& fix) {
  ASSIGN_OR_RETURN(int fd, open_private_dir(dir, what, fix));
  ::close(fd);
  return Status::Ok();
}

namespace {
constexpr const char* kSocketDirFix =
    "remove it, or use a socket in a directory that only you can change (--socket or "
    "$VOLTREE_SOCKET)";
std::string socket_dir_of(const std::string& socket_path) {
  std::string dir = std::filesystem::path(socket_path).parent_path().string();
  return dir.empty() ? "." : dir;
}
}  // namespace

Status check_socket_dir(const std::string& socket_path) {
  Status s = check_private_dir(socket_dir_of(socket_path), "socket directory", kSocketDirFix);
  return s.IsNotFound() ? Status::Ok() : s;
}

Status check_shared_socket_dir(const std::string& socket_path, uid_t* owner) {
  *owner = ::geteuid();
  auto fd = open_checked_dir(socket_dir_of(socket_path), "socket directory", kSocketDirFix,
                             true, owner);
  if (!fd.ok()) return fd.status().IsNotFound() ? Status::Ok() : fd.status();
  ::close(*fd);
  return Status::Ok();
}

}  // namespace voltree
