#include "client/segment_view.h"

#include <sys/stat.h>

#include <boost/interprocess/mapped_region.hpp>
#include <boost/interprocess/shared_memory_object.hpp>
#include <cerrno>
#include <cstring>
#include <optional>

namespace voltree::client {

namespace bip = boost::interprocess;

struct SegmentView::Impl {
  std::optional<bip::shared_memory_object> shm;
  std::optional<bip::mapped_region> region;
};

SegmentView::~SegmentView() = default;

Result<std::unique_ptr<SegmentView>> SegmentView::Attach(const std::string& name,
                                                         uint64_t expected_bytes,
                                                         uid_t owner) {
  std::unique_ptr<SegmentView> v(new SegmentView());
  v->impl_ = std::make_unique<Impl>();
  try {
    v->impl_->shm.emplace(bip::open_only, name.c_str(), bip::read_only);
    struct stat st;
    if (owner != static_cast<uid_t>(-1) &&
        (::fstat(v->impl_->shm->get_mapping_handle().handle, &st) != 0 || st.st_uid != owner)) {
      return Status::IoError("segment " + name + " does not belong to the daemon's uid " +
                             std::to_string(owner) + "; refusing to read it");
    }
    bip::offset_t size = 0;
    if (!v->impl_->shm->get_size(size) || static_cast<uint64_t>(size) != expected_bytes) {
      return Status::Corruption("segment " + name + " is " + std::to_string(size) +
                                " bytes, the daemon said " + std::to_string(expected_bytes));
    }
    v->impl_->region.emplace(*v->impl_->shm, bip::read_only, 0, expected_bytes);
  } catch (const bip::interprocess_exception& e) {
    if (e.get_error_code() == bip::not_found_error) {
      return Status::NotFound("segment " + name + ": " + e.what());
    }
    return Status::IoError("segment " + name + ": " + e.what());
  }
  v->base_ = static_cast<const uint8_t*>(v->impl_->region->get_address());
  std::memcpy(&v->header_, v->base_, sizeof(v->header_));
  const wire::SegmentHeader& h = v->header_;
  if (std::memcmp(h.magic, wire::kSegmentMagic, sizeof(h.magic)) != 0) {
    return Status::Corruption("segment " + name + ": bad magic");
  }
  if (h.layout_version != wire::kSegmentLayoutVersion) {
    return Status::Unsupported("segment " + name + ": layout version " +
                               std::to_string(h.layout_version));
  }
  const uint64_t info_end = h.slot_info_offset + uint64_t{h.slot_count} * sizeof(wire::SlotInfo);
  bool classes_ok = h.class_count >= 1 && h.class_count <= wire::kMaxSlotClasses &&
                    h.slots_per_chunk_max >= 1 &&
                    uint64_t{h.chunk_count} * h.slots_per_chunk_max == h.slot_count;
  for (uint32_t k = 0; classes_ok && k < h.class_count; ++k) {
    classes_ok = h.classes[k].stride > 0 && h.classes[k].per_chunk >= 1 &&
                 h.classes[k].per_chunk <= h.slots_per_chunk_max &&
                 h.classes[k].stride * h.classes[k].per_chunk <= h.chunk_bytes;
  }
  if (h.segment_bytes != expected_bytes || h.slot_info_offset < sizeof(h) ||
      info_end > h.slots_offset || h.slot_stride == 0 || !classes_ok ||
      h.slots_offset + uint64_t{h.chunk_count} * h.chunk_bytes > expected_bytes) {
    return Status::Corruption("segment " + name + ": inconsistent header");
  }
  return v;
}

}  // namespace voltree::client
