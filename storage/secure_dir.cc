#include "storage/secure_dir.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>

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

Result<int> open_private_dir(const std::string& dir, const std::string& what,
                             const std::string& fix) {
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
  } else if (!trusted_uid(st.st_uid)) {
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
  return fd;
}

Status check_private_dir(const std::string& dir, const std::string& what,
                         const std::string& fix) {
  ASSIGN_OR_RETURN(int fd, open_private_dir(dir, what, fix));
  ::close(fd);
  return Status::Ok();
}

Status check_socket_dir(const std::string& socket_path) {
  std::string dir = std::filesystem::path(socket_path).parent_path().string();
  if (dir.empty()) dir = ".";
  Status s = check_private_dir(
      dir, "socket directory",
      "remove it, or use a socket in a directory that only you can change (--socket or "
      "$VOLTREE_SOCKET)");
  return s.IsNotFound() ? Status::Ok() : s;
}

}  // namespace voltree
