// ν of a node, asked by the LOD selection for the nodes its refinement reaches (issue 21):
// the selector holds no array over every node. VisibilityField (render/visibility.h)
// evaluates an estimate's tables on demand; ArrayVisibility adapts a per-node array (tests,
// tools, the oracle of `voltree compare`).
#pragma once

#include <cstdint>

#include "storage/types.h"

namespace voltree::render {

class NodeVisibility {
 public:
  virtual ~NodeVisibility() = default;
  // ν of node i (the model's dense index), whose physical box is [lo, hi]
  // (LodSelector::physical_box); O(1).
  virtual float nu(int64_t i, const Vec3& lo, const Vec3& hi) const = 0;
};

// ν = values[i]: an array over every node, dense index. `values` outlives the adapter.
class ArrayVisibility final : public NodeVisibility {
 public:
  explicit ArrayVisibility(const float* values) : values_(values) {}
  float nu(int64_t i, const Vec3&, const Vec3&) const override { return values_[i]; }

 private:
  const float* values_;
};

}  // namespace voltree::render
