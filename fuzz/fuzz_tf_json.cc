// The ParaView colour-map preset parser (`--tf FILE`): any bytes give a transfer function
// or an InvalidArgument, and an accepted one evaluates to finite colours in [0, 1].
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "storage/transfer_function.h"

using namespace voltree;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  auto tf = TransferFunction::ParseParaView(std::string(reinterpret_cast<const char*>(data), size),
                                            "fuzz");
  if (!tf.ok()) return 0;
  for (const Rgba& c : tf->table(64, -1.0, 1e4)) {
    for (float v : {c.r, c.g, c.b, c.a}) {
      if (!(v >= 0 && v <= 1)) std::abort();
    }
  }
  (void)tf->in_stored_units(2.0, -1024.0).sample(0.5);
  return 0;
}
