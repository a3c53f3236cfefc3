#include "mpi/compositor.h"

#include <IceT.h>
#include <IceTMPI.h>

#include <chrono>
#include <cstring>

#include "mpi/mpi_util.h"

namespace voltree::mpi {

bool parse_composite_strategy(const std::string& name, CompositeStrategy* out) {
  for (CompositeStrategy s : {CompositeStrategy::kRadixK, CompositeStrategy::kTree, CompositeStrategy::kBswap}) {
    if (name == composite_strategy_name(s)) {
      *out = s;
      return true;
    }
  }
  return false;
}

const char* composite_strategy_name(CompositeStrategy s) {
  switch (s) {
    case CompositeStrategy::kRadixK: return "radix-k";
    case CompositeStrategy::kTree: return "tree";
    case CompositeStrategy::kBswap: return "bswap";
  }
  return "?";
}

struct Compositor::Impl {
  IceTCommunicator comm = nullptr;
  IceTContext context = nullptr;
  CompositeStrategy strategy = CompositeStrategy::kRadixK;
  int width = 0, height = 0;
};

Result<std::unique_ptr<Compositor>> Compositor::Create(CompositeStrategy strategy) {
  std::unique_ptr<Compositor> c(new Compositor());
  c->impl_ = std::make_unique<Impl>();
  Impl& m = *c->impl_;
  m.strategy = strategy;
  m.comm = icetCreateMPICommunicator(MPI_COMM_WORLD);
  if (m.comm == nullptr) return Status::Internal("IceT: no communicator");
  m.context = icetCreateContext(m.comm);
  icetDiagnostics(ICET_DIAG_ERRORS | ICET_DIAG_ALL_NODES);
  icetSetColorFormat(ICET_IMAGE_COLOR_RGBA_FLOAT);
  icetSetDepthFormat(ICET_IMAGE_DEPTH_NONE);
  icetCompositeMode(ICET_COMPOSITE_MODE_BLEND);
  icetEnable(ICET_ORDERED_COMPOSITE);
  // One tile (the image) shown on rank 0: the sequential strategy composites each tile
  // with the single-image strategy, which does the work.
  icetStrategy(ICET_STRATEGY_SEQUENTIAL);
  switch (strategy) {
    case CompositeStrategy::kRadixK: icetSingleImageStrategy(ICET_SINGLE_IMAGE_STRATEGY_RADIXK); break;
    case CompositeStrategy::kTree: icetSingleImageStrategy(ICET_SINGLE_IMAGE_STRATEGY_TREE); break;
    case CompositeStrategy::kBswap: icetSingleImageStrategy(ICET_SINGLE_IMAGE_STRATEGY_BSWAP); break;
  }
  if (icetGetError() != ICET_NO_ERROR) return Status::Internal("IceT: setting up the context failed");
  return c;
}

Compositor::~Compositor() {
  if (impl_ && impl_->context) icetDestroyContext(impl_->context);
  if (impl_ && impl_->comm) icetDestroyMPICommunicator(impl_->comm);
}

Status Compositor::composite(const std::vector<float>& rgba, int width, int height, const std::vector<int>& order,
                             std::vector<float>* out, CompositeStats* stats) {
  Impl& m = *impl_;
  icetSetContext(m.context);
  if (rgba.size() != static_cast<size_t>(width) * height * 4) {
    return Status::InvalidArgument("compositor: the image is not width x height RGBA");
  }
  if (order.size() != static_cast<size_t>(ranks())) {
    return Status::InvalidArgument("compositor: the order must name every rank once");
  }
  if (width != m.width || height != m.height) {
    icetResetTiles();
    icetAddTile(0, 0, width, height, 0);
    m.width = width;
    m.height = height;
  }
  icetCompositeOrder(order.data());
  // No bounds: every rank may cover the whole image (IceT then blends it all; a rank's
  // transparent pixels are skipped by its run-length coding of inactive pixels).
  const IceTDouble identity[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
  const IceTFloat background[4] = {0, 0, 0, 0};
  const auto t0 = std::chrono::steady_clock::now();
  IceTImage image = icetCompositeImage(rgba.data(), nullptr, nullptr, identity, identity, background);
  stats->wall_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  if (icetGetError() != ICET_NO_ERROR) return Status::Internal("IceT: compositing failed");
  IceTDouble t = 0;
  icetGetDoublev(ICET_COMPOSITE_TIME, &t);
  stats->composite_ms = t * 1e3;
  icetGetDoublev(ICET_BLEND_TIME, &t);
  stats->blend_ms = t * 1e3;
  IceTInt bytes = 0;
  icetGetIntegerv(ICET_BYTES_SENT, &bytes);
  stats->bytes_sent = bytes;
  out->clear();
  if (rank() == 0) {
    if (icetImageIsNull(image) || icetImageGetWidth(image) != width || icetImageGetHeight(image) != height) {
      return Status::Internal("IceT: rank 0 got no image of the frame's size");
    }
    const IceTFloat* colour = icetImageGetColorcf(image);
    out->assign(colour, colour + rgba.size());
  }
  return Status::Ok();
}

}  // namespace voltree::mpi
