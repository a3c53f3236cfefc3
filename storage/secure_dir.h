// The directories that hold a rendezvous between processes — voltreed's socket, the disk
// tier's spill file — must be changeable only by the process's own user or root, or
// another local user could put a fake daemon behind the socket or a symlink where the
// spill file goes (issue 17 items 6 and 7; docs/SECURITY.md).
#pragma once

#include <sys/types.h>

#include <string>

#include "storage/status.h"

namespace voltree {

// Opens `dir` (O_DIRECTORY | O_NOFOLLOW) and checks it: a real directory, not a symlink,
// owned by the effective uid or root, and not writable by group or others; every
// ancestor must not be writable by others unless it is sticky (like /tmp). Returns the
// open descriptor (the caller closes it) so that files can be made with openat() in the
// very directory that was checked. `what` names the directory in the error ("socket
// directory"), `fix` ends it with what to do. NotFound when `dir` does not exist.
Result<int> open_private_dir(const std::string& dir, const std::string& what,
                             const std::string& fix);

// The same check without keeping the descriptor.
Status check_private_dir(const std::string& dir, const std::string& what,
                         const std::string& fix);

// The check of the directory that holds a Unix socket (voltreed's and its clients'), with
// the fix spelled out. Ok when the directory does not exist yet: there is nothing to
// connect to, and the daemon creates it 0700 (0750 with --group).
Status check_socket_dir(const std::string& socket_path);

// A client's check of a socket the user named (--socket): the same, except that the
// directory may belong to another user when it is shared with one of our groups and
// nobody else (mode ---rwx---- or less for others; a daemon shared through --group makes
// its directory 0750 with that group): *owner gets the directory's owner, the one other uid
// whose daemon may then be trusted behind that socket. A directory others may enter
// (another user's 0755 squat) is refused as before.
Status check_shared_socket_dir(const std::string& socket_path, uid_t* owner);

// Whether a peer process or a file owner with this uid may be trusted: ourselves or root.
bool trusted_uid(uid_t uid);

}  // namespace voltree
