#include "render/single_volume.h"

namespace voltree::render {

Status load_single_volume(Renderer& renderer, BlockSource& source, std::chrono::milliseconds timeout) {
  const Layout& layout = renderer.volume().layout;
  ASSIGN_OR_RETURN(std::unique_ptr<Lease> lease, source.acquire(layout.level_nodes(layout.leaf_level())));
  RETURN_IF_ERROR(lease->wait_all(timeout));
  ASSIGN_OR_RETURN(std::vector<uint8_t> volume,
                   Renderer::assemble_single_volume(renderer.volume(), lease->ready()));
  return renderer.set_single_volume(volume.data());
}

}  // namespace voltree::render
