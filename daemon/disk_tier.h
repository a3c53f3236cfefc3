// DiskTier: where blocks evicted from RAM go (--spill-dir, within --disk bytes), so that a
// block that was expensive to rebuild comes back with one read. LFU like the RAM tier
// (lfu.h), checksummed, and it survives a restart of the daemon.
//
// One file, SPILL_DIR/blocks.dat, held with an exclusive flock (one daemon per spill dir),
// grown sparsely to its capacity:
//
//   offset 0            4096                 4096 + stride          4096 + 2 stride
//   +-------------------+--------------------+----------------------+-----
//   | DiskFileHeader    | slot 0             | slot 1               | ...
//   +-------------------+--------------------+----------------------+-----
//   slot: DiskSlotHeader (64 B) | payload (the block's voxels) | zero pad to `stride`
//
// Each slot describes itself (no separate index to get out of step): a header names the
// block (store fingerprint + node), its LFU word, the payload's XXH64, and ends with the
// XXH64 of the header itself. At start-up the tier reads every slot header; a header that
// fails its checksum frees the slot. A payload is checked when it is read back; one that
// fails is reported as Corruption, its slot dropped, and the caller rebuilds the block from
// the store: a flipped bit is never served. A write that fails (disk full, I/O error)
// frees its slot and turns spilling off for the rest of the run, with one logged error;
// reads and serving go on.
//
// Thread-safety: the index (find/reserve/commit/...) belongs to the server thread; the
// block I/O (write_block/read_block) may run on worker threads at the same time, on
// slots the server thread has reserved for them.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include "daemon/lfu.h"
#include "daemon/slot_table.h"
#include "storage/node_id.h"
#include "storage/status.h"

namespace voltree::daemon {

// The I/O seam under the disk tier (the real one is a POSIX file; tests wrap it to inject
// faults). Calls may come from several threads at once. Errors: IoError with errno text.
class BlockFile {
 public:
  virtual ~BlockFile() = default;
  virtual Status read_at(void* buf, size_t n, uint64_t offset) = 0;  // all n bytes or error
  virtual Status write_at(const void* a, size_t an, const void* b, size_t bn,
                          uint64_t offset) = 0;  // a then b, contiguous, all or error
  virtual Status resize(uint64_t bytes) = 0;
  virtual Result<uint64_t> size() = 0;
  virtual Status sync() = 0;
};

// Opens (creating) `path` with an exclusive, non-blocking flock; never through a symlink
// (O_NOFOLLOW), created with O_EXCL, and only a regular file of ours with one link (made
// 0600). Errors: IoError; Unavailable when another process holds the lock.
Result<std::unique_ptr<BlockFile>> open_posix_block_file(const std::string& path);

// Stored on disk: do not change (bump kDiskFormatVersion).
inline constexpr char kDiskMagic[16] = "voltreed-spill1";
inline constexpr uint32_t kDiskFormatVersion = 1;
inline constexpr uint64_t kDiskHeaderBytes = 4096;
inline constexpr uint64_t kDiskSlotMagic = 0x314c4c4950535456ull;  // "VTSPILL1"

struct DiskFileHeader {
  char magic[16];
  uint32_t version;
  uint32_t header_bytes;
  uint64_t stride;            // bytes per slot
  uint64_t payload_capacity;  // largest payload a slot holds
  uint64_t slot_count;
  uint64_t checksum;          // XXH64 of the fields above
};
static_assert(sizeof(DiskFileHeader) == 56);

struct DiskSlotHeader {
  uint64_t magic;          // kDiskSlotMagic; 0 = free
  uint64_t fingerprint;    // the store's (catalogue.h)
  uint64_t node;           // NodeId::raw()
  uint64_t lfu;            // lfu.h word when written (or flushed)
  uint64_t payload_xxh64;
  uint32_t payload_bytes;
  uint32_t reserved;       // 0
  uint64_t sequence;       // write order: the newest copy wins a duplicate at start-up
  uint64_t header_xxh64;   // XXH64 of the 56 bytes above
};
static_assert(sizeof(DiskSlotHeader) == 64);

class DiskTier {
 public:
  struct Options {
    std::string dir;                // created if missing (mode 0700)
    uint64_t capacity_bytes = 0;    // the tier's size on disk, header included
    uint64_t payload_capacity = 0;  // largest block (the segment's slot bytes)
    LfuParams lfu;
  };
  // What the start-up scan found.
  struct ScanReport {
    uint32_t valid = 0, bad_headers = 0, duplicates = 0;
    bool reformatted = false;
  };

  // Opens or creates the tier. `file` replaces the POSIX file (tests); default nullptr.
  static Result<std::unique_ptr<DiskTier>> Open(const Options& o,
                                                std::unique_ptr<BlockFile> file = nullptr);
  ~DiskTier();

  uint32_t slot_count() const { return static_cast<uint32_t>(entries_.size()); }
  uint32_t valid_count() const { return valid_; }
  uint64_t evictions() const { return evictions_; }
  bool writable() const { return writable_; }
  const ScanReport& scan_report() const { return scan_; }
  uint64_t stride() const { return stride_; }
  // Byte offset of a slot's header in blocks.dat (tests flip bits there).
  uint64_t slot_offset(uint32_t dslot) const { return kDiskHeaderBytes + dslot * stride_; }

  // ---- index: server thread only -------------------------------------------------

  // The valid slot holding (fingerprint, node), or kNoSlot.
  uint32_t find(uint64_t fingerprint, NodeId node) const;
  uint64_t lfu(uint32_t dslot) const { return entries_[dslot].lfu; }
  uint32_t payload_bytes(uint32_t dslot) const { return entries_[dslot].bytes; }

  // Reserves a slot for writing a block, evicting the LFU valid entry not being read if
  // none is free. nullopt when spilling is off, the block is larger than a slot, or every
  // slot is busy. REQUIRES: find(fingerprint, node) == kNoSlot.
  std::optional<uint32_t> reserve(uint64_t fingerprint, NodeId node, uint64_t lfu,
                                  uint32_t bytes, uint32_t now);
  // The write to a reserved slot finished: valid, or (error) freed and spilling turned off.
  void commit(uint32_t dslot, const Status& write_status);
  // A worker is about to read / has read the slot (a slot being read is not evicted).
  void begin_read(uint32_t dslot) { ++entries_[dslot].readers; ++entries_[dslot].stamp; }
  // The read's status: Corruption (a checksum failed) or IoError drops the entry.
  void end_read(uint32_t dslot, const Status& read_status);
  // The RAM tier evicted a block that is already on disk: keep its newer LFU word.
  void update_lfu(uint32_t dslot, uint64_t lfu);
  uint64_t corrupt_reads() const { return corrupt_reads_; }
  uint64_t read_errors() const { return read_errors_; }
  uint64_t write_errors() const { return write_errors_; }

  // ---- block I/O: any thread, on a slot reserved / begun by the server thread -------

  Status write_block(uint32_t dslot, uint64_t fingerprint, NodeId node, uint64_t lfu,
                     const void* payload, uint32_t bytes);
  // Reads and checks the payload into out (bytes). Corruption when a checksum or the
  // header's key does not match; IoError when the read fails.
  Status read_block(uint32_t dslot, uint64_t fingerprint, NodeId node, void* out,
                    uint32_t bytes) const;

  // Writes the changed LFU words into their headers and syncs (clean shutdown).
  Status flush();

 private:
  enum class State : uint8_t { kFree, kWriting, kValid };
  struct Entry {
    uint64_t fingerprint = 0;
    NodeId node;
    uint64_t lfu = 0;
    uint64_t last_visit = 0;
    uint64_t stamp = 0;
    uint64_t sequence = 0;
    uint32_t bytes = 0;
    uint32_t readers = 0;
    State state = State::kFree;
    bool lfu_dirty = false;
  };
  struct Key {
    uint64_t fingerprint;
    uint64_t node;
    bool operator==(const Key&) const = default;
  };
  struct KeyHash {
    size_t operator()(const Key& k) const noexcept {
      uint64_t x = (k.node ^ (k.fingerprint * 0xff51afd7ed558ccdull)) * 0x9E3779B97F4A7C15ull;
      return static_cast<size_t>(x ^ (x >> 29));
    }
  };

  DiskTier() : pool_(1) {}
  Status format(uint64_t slot_count);
  Status write_file_header(uint64_t slot_count);
  Status scan(uint64_t slots);
  void drop(uint32_t dslot);
  std::optional<uint32_t> pick_victim(uint32_t now);

  Options opt_;
  std::unique_ptr<BlockFile> file_;
  uint64_t stride_ = 0;
  std::vector<Entry> entries_;
  std::vector<uint32_t> free_;
  std::unordered_map<Key, uint32_t, KeyHash> index_;
  EvictionPool pool_;
  uint64_t visit_clock_ = 0;
  std::atomic<uint64_t> sequence_{1};
  uint32_t valid_ = 0;
  uint64_t evictions_ = 0, corrupt_reads_ = 0, read_errors_ = 0, write_errors_ = 0;
  bool writable_ = true;
  ScanReport scan_;
};

}  // namespace voltree::daemon
