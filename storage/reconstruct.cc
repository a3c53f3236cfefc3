#include "storage/reconstruct.h"

#include <vector>

#include "storage/node_codec.h"

namespace voltree {

Reconstructor::Reconstructor(const Store& store)
    : store_(store),
      block_bytes_(static_cast<size_t>(store.layout().voxels_with_apron()) *
                   dtype_size(store.meta().dtype)) {}

Status Reconstructor::from_parent(NodeId n, const void* parent_voxels, void* out) const {
  const Layout& layout = store_.layout();
  if (!layout.exists(n)) return Status::InvalidArgument(n.ToString() + ": no such node");
  ASSIGN_OR_RETURN(NodeRecord rec, store_.node(n));
  if (rec.is_constant()) {
    fill_constant(layout, store_.meta().dtype, rec.constant, out);
    return Status::Ok();
  }
  Status s = store_.read_coefficients(n, [&](std::string_view coef) {
    return decode_node(layout, n, store_.meta().dtype, coef, parent_voxels, out);
  });
  if (s.IsNotFound()) return Status::Corruption(n.ToString() + ": coefficients missing");
  return s.WithContext(store_.path());
}

Status Reconstructor::reconstruct(NodeId n, void* out) const {
  const Layout& layout = store_.layout();
  if (!layout.exists(n)) return Status::InvalidArgument(n.ToString() + ": no such node");
  std::vector<NodeId> chain{n};
  while (chain.back().level() > 0) chain.push_back(layout.parent(chain.back()));
  thread_local std::vector<char> a, b;
  a.resize(block_bytes_);
  b.resize(block_bytes_);
  const void* parent = nullptr;
  for (size_t i = chain.size(); i-- > 0;) {
    void* dst = i == 0 ? out : (i % 2 ? a.data() : b.data());
    RETURN_IF_ERROR(from_parent(chain[i], parent, dst));
    parent = dst;
  }
  return Status::Ok();
}

}  // namespace voltree
