// The sub-command registry and the failure line (tools/command.h), shared by `voltree` and
// `voltree-mpi` (mpi/).
#include "tools/command.h"

#include <cstdio>
#include <unistd.h>

namespace voltree::tools {

std::vector<Command>& mutable_commands() {
  static std::vector<Command> c;
  return c;
}
bool register_command(const Command& c) {
  mutable_commands().push_back(c);
  return true;
}
const std::vector<Command>& commands() { return mutable_commands(); }

int fail(const char* command, const Status& s) {
  std::fprintf(stderr, "voltree %s: %s\n", command, s.ToString().c_str());
  return 1;
}

bool stderr_is_tty() { return isatty(2) == 1; }

std::string size_ratio_text(double r) {
  char s[48];
  if (r >= 1 || !(r > 0))
    std::snprintf(s, sizeof s, "%.2fx smaller", r);
  else
    std::snprintf(s, sizeof s, "%.2fx larger", 1 / r);
  return s;
}

}  // namespace voltree::tools
