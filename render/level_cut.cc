#include "render/level_cut.h"

namespace voltree::render {

int level_for_budget(const Layout& layout, int64_t budget) {
  if (budget <= 0) return layout.leaf_level();
  int level = 0;
  for (int l = 1; l < layout.levels(); ++l) {
    if (layout.grid(l).count() > budget) break;
    level = l;
  }
  return level;
}

std::vector<NodeId> level_cut(const Layout& layout, int64_t budget) {
  return layout.level_nodes(level_for_budget(layout, budget));
}

Result<FrameStats> draw_from_source(Renderer& renderer, BlockSource& source,
                                    const std::vector<NodeId>& cut, const Camera& camera,
                                    std::chrono::milliseconds timeout) {
  ASSIGN_OR_RETURN(std::unique_ptr<Lease> lease, source.acquire(cut));
  RETURN_IF_ERROR(lease->wait_all(timeout));
  return renderer.draw(camera, lease->ready());
}

Status load_single_volume(Renderer& renderer, BlockSource& source, std::chrono::milliseconds timeout) {
  const Layout& layout = renderer.volume().layout;
  ASSIGN_OR_RETURN(std::unique_ptr<Lease> lease, source.acquire(layout.level_nodes(layout.leaf_level())));
  RETURN_IF_ERROR(lease->wait_all(timeout));
  ASSIGN_OR_RETURN(std::vector<uint8_t> volume,
                   Renderer::assemble_single_volume(renderer.volume(), lease->ready()));
  return renderer.set_single_volume(volume.data());
}

}  // namespace voltree::render
