#include "storage/orientation.h"

namespace voltree {

std::string orientation_code_name(int code) {
  switch (code) {
    case 1: return "scanner";
    case 2: return "aligned";
    case 3: return "talairach";
    case 4: return "mni";
    case 5: return "template";
  }
  return "code " + std::to_string(code);
}

}  // namespace voltree
