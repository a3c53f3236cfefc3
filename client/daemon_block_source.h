// DaemonBlockSource: the BlockSource (storage/block_source.h) served by voltreed — blocks
// are zero-copy, read-only views into the daemon's shared segment.
//
// acquire() sends the cut with priorities falling from 1 (first block) towards 0, so the
// daemon rebuilds the missing blocks in the caller's order, and returns at once with the
// resident blocks ready; poll() / wait_all() take in the rest as the daemon announces
// them. Destroying the Lease releases its pins.
//
// Lifetime: a BlockView points into the segment and is valid until its Lease is destroyed.
// Leases share ownership of the connection, so they may outlive the source.
// Thread-safety: acquire and publish_visibility from any thread (the connection
// serialises them); one Lease is used by one thread at a time.
#pragma once

#include <memory>
#include <string>

#include "client/client.h"
#include "storage/block_source.h"

namespace voltree::client {

class BufferPool;

class DaemonBlockSource final : public BlockSource {
 public:
  // Opens `store_path` on the daemon behind `client`. expected_fingerprint, when not 0, is
  // Store::fingerprint() of the store the caller has open: a daemon serving another file at
  // that path (the store was re-imported since one of the two opened it) is refused, since
  // its blocks would not match the caller's tables. Errors: NotFound (not served),
  // Unavailable (another version of the store), and those of Client::open.
  static Result<std::unique_ptr<DaemonBlockSource>> Open(std::shared_ptr<Client> client,
                                                         const std::string& store_path,
                                                         uint64_t expected_fingerprint = 0);
  ~DaemonBlockSource() override;

  // Errors: InvalidArgument for an id not in the store (checked here; the daemon would
  // close the connection), ResourceExhausted for a cut over the cache's bound.
  Result<std::unique_ptr<Lease>> acquire(const std::vector<NodeId>& cut) override;
  Status publish_visibility(const std::vector<std::pair<NodeId, float>>& visibility) override;
  const char* kind() const override { return "daemon"; }
  // The one place the size of a streamed part comes from (render/frame.h): half of
  // SegmentView::batch_blocks, which is three quarters of this connection's fair share of
  // the daemon's cache now (the share changes as viewers come and go; the last quarter is
  // for the ancestors a cold part's rebuilds pin), because a streaming frame holds two
  // parts at once (it acquires part k+1 while it draws part k). Within the protocol's
  // kMaxCutBlocks. A lease over the share waits until this connection holds nothing else;
  // one whose blocks and ancestors exceed the lease capacity is refused (ResourceExhausted).
  size_t max_batch_blocks() const override;
  // The most blocks (with their ancestors) one acquire may ask for at all
  // (SegmentHeader::lease_capacity).
  // In this store's blocks (its slot class's cost: daemon/README.md, "Slot size classes").
  uint32_t lease_capacity() const {
    const SegmentView& seg = client_->segment();
    const uint32_t cls = wire::slot_class_for(seg.header(), info_->block_bytes);
    if (cls >= seg.header().class_count) return seg.lease_capacity();
    return static_cast<uint32_t>(seg.lease_capacity_bytes() /
                                 std::max<uint64_t>(wire::slot_cost(seg.header(), cls), 1));
  }

  const DatasetInfo& dataset() const { return *info_; }
  Client& client() { return *client_; }
  // False once the connection broke (the daemon exited or closed it).
  bool connected() const { return client_->connected(); }
  bool connection_lost() const override { return !connected(); }

 private:
  DaemonBlockSource(std::shared_ptr<Client> client, DatasetInfo info);
  std::shared_ptr<Client> client_;
  std::shared_ptr<const DatasetInfo> info_;  // shared with the leases, which may outlive us
  Layout layout_;
  wire::NodeGeometry geometry_;
  std::shared_ptr<BufferPool> pool_;         // lease buffers, recycled
};

}  // namespace voltree::client
