// Sort-last compositing of the ranks' images with IceT (the compositing engine ParaView and
// VisIt use): premultiplied RGBA float images of one size, blended front to back in a given
// rank order (IceT's ordered BLEND: dst = dst + (1 - dst.a) * src, the renderer's own
// accumulation), gathered on rank 0.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "storage/status.h"

namespace voltree::mpi {

enum class CompositeStrategy { kRadixK, kTree, kBswap };
// "radix-k", "tree", "bswap": IceT's single-image strategies (radix-k: Peterka et al. 2009;
// tree: pairs blended up a binary tree; bswap: binary swap).
bool parse_composite_strategy(const std::string& name, CompositeStrategy* out);
const char* composite_strategy_name(CompositeStrategy s);

struct CompositeStats {
  double composite_ms = 0;   // IceT's own time in compositing (ICET_COMPOSITE_TIME)
  double blend_ms = 0;       // of which blending pixels (ICET_BLEND_TIME)
  double wall_ms = 0;        // the call on this rank
  int64_t bytes_sent = 0;    // by this rank (ICET_BYTES_SENT)
};

class Compositor {
 public:
  // A collective over MPI_COMM_WORLD: every rank creates one.
  static Result<std::unique_ptr<Compositor>> Create(CompositeStrategy strategy);
  ~Compositor();

  // Blends every rank's `rgba` (width * height * 4 floats, premultiplied, rows in any order
  // as long as every rank's is the same) in `order` (ranks nearest first). On rank 0 the
  // result (same layout) is in *out; elsewhere *out is left empty. A collective.
  Status composite(const std::vector<float>& rgba, int width, int height, const std::vector<int>& order,
                   std::vector<float>* out, CompositeStats* stats);

 private:
  Compositor() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace voltree::mpi
