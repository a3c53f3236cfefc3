#include "daemon/disk_tier.h"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <sys/uio.h>
#include <unistd.h>
#include <xxhash.h>

#include <cerrno>
#include <cstring>
#include <filesystem>

#include <spdlog/spdlog.h>

#include "storage/secure_dir.h"

namespace voltree::daemon {

namespace {

uint64_t round_up(uint64_t v, uint64_t a) { return (v + a - 1) / a * a; }

Status errno_status(const std::string& what) {
  return Status::IoError(what + ": " + std::strerror(errno));
}

class PosixBlockFile final : public BlockFile {
 public:
  PosixBlockFile(int fd, std::string path) : fd_(fd), path_(std::move(path)) {}
  ~PosixBlockFile() override { ::close(fd_); }

  Status read_at(void* buf, size_t n, uint64_t offset) override {
    auto* p = static_cast<uint8_t*>(buf);
    while (n > 0) {
      ssize_t r = ::pread(fd_, p, n, static_cast<off_t>(offset));
      if (r < 0) {
        if (errno == EINTR) continue;
        return errno_status(path_ + ": read");
      }
      if (r == 0) return Status::IoError(path_ + ": read past the end of the file");
      p += r;
      n -= static_cast<size_t>(r);
      offset += static_cast<uint64_t>(r);
    }
    return Status::Ok();
  }

  Status write_at(const void* a, size_t an, const void* b, size_t bn, uint64_t offset) override {
    iovec iov[2] = {{const_cast<void*>(a), an}, {const_cast<void*>(b), bn}};
    int first = 0;
    while (first < 2) {
      if (iov[first].iov_len == 0) {
        ++first;
        continue;
      }
      ssize_t w = ::pwritev(fd_, iov + first, 2 - first, static_cast<off_t>(offset));
      if (w < 0) {
        if (errno == EINTR) continue;
        return errno_status(path_ + ": write");
      }
      if (w == 0) return Status::IoError(path_ + ": write returned 0");
      offset += static_cast<uint64_t>(w);
      size_t left = static_cast<size_t>(w);
      while (left > 0 && first < 2) {
        size_t take = std::min(left, iov[first].iov_len);
        iov[first].iov_base = static_cast<uint8_t*>(iov[first].iov_base) + take;
        iov[first].iov_len -= take;
        left -= take;
        if (iov[first].iov_len == 0) ++first;
      }
    }
    return Status::Ok();
  }

  Status resize(uint64_t bytes) override {
    if (::ftruncate(fd_, static_cast<off_t>(bytes)) != 0) return errno_status(path_ + ": resize");
    return Status::Ok();
  }
  Result<uint64_t> size() override {
    struct stat st;
    if (::fstat(fd_, &st) != 0) return errno_status(path_ + ": stat");
    return static_cast<uint64_t>(st.st_size);
  }
  Status sync() override {
    if (::fdatasync(fd_) != 0) return errno_status(path_ + ": sync");
    return Status::Ok();
  }

 private:
  int fd_;
  std::string path_;
};

uint64_t header_checksum(const DiskFileHeader& h) {
  return XXH64(&h, offsetof(DiskFileHeader, checksum), 0);
}
uint64_t slot_header_checksum(const DiskSlotHeader& h) {
  return XXH64(&h, offsetof(DiskSlotHeader, header_xxh64), 0);
}

}  // namespace

Result<std::unique_ptr<BlockFile>> open_posix_block_file(const std::string& path) {
  // Never through a symlink, and a new file only where none was (O_EXCL): a link planted
  // where the file goes would otherwise have its target overwritten (as root: any file).
  int fd = ::open(path.c_str(), O_RDWR | O_CLOEXEC | O_NOFOLLOW);
  if (fd < 0 && errno == ENOENT) {
    fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_EXCL | O_NOFOLLOW | O_CLOEXEC, 0600);
  }
  if (fd < 0) {
    if (errno == ELOOP) {
      return Status::IoError(path + " is a symbolic link; refusing to follow it: remove it");
    }
    return errno_status(path + ": open");
  }
  struct stat st;
  if (::fstat(fd, &st) != 0) {
    Status s = errno_status(path + ": stat");
    ::close(fd);
    return s;
  }
  // A hard link to someone else's file passes O_NOFOLLOW; it has their owner or a second link.
  if (!S_ISREG(st.st_mode) || st.st_uid != ::geteuid() || st.st_nlink != 1) {
    ::close(fd);
    return Status::IoError(path + " is not a plain file of yours with one link (owner uid " +
                           std::to_string(st.st_uid) + ", " + std::to_string(st.st_nlink) +
                           " links); refusing to write it: remove it");
  }
  if ((st.st_mode & 077) && ::fchmod(fd, 0600) != 0) {
    Status s = errno_status(path + ": chmod 0600");
    ::close(fd);
    return s;
  }
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    int e = errno;
    ::close(fd);
    if (e == EWOULDBLOCK) {
      return Status::Unavailable(path + " is in use by another voltreed (one per spill dir)");
    }
    errno = e;
    return errno_status(path + ": lock");
  }
  return std::unique_ptr<BlockFile>(new PosixBlockFile(fd, path));
}

namespace {

// The spill directory, created if missing, must be one that only we (or root) can
// change; it is made 0700 when it is ours (spilled blocks are the volume's voxels).
Status prepare_spill_dir(const std::string& dir) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return Status::IoError("spill dir " + dir + ": " + ec.message());
  ASSIGN_OR_RETURN(int fd, open_private_dir(dir, "spill dir",
                                            "remove it, or name another with --spill-dir"));
  struct stat st;
  Status s;
  if (::fstat(fd, &st) != 0) {
    s = errno_status("spill dir " + dir + ": stat");
  } else if ((st.st_mode & 077) && st.st_uid == ::geteuid() && ::fchmod(fd, 0700) != 0) {
    s = errno_status("spill dir " + dir + ": chmod 0700");
  }
  ::close(fd);
  return s;
}

}  // namespace

namespace {

// blocks.dat is sparse, so a tier larger than the free space opened and then filled the
// disk as it spilled (a --disk of 1T was taken with 50 GB free). As the segment against
// /dev/shm: refused with the numbers. The file's own blocks count as free.
Status check_free_space(const std::string& dir, uint64_t capacity) {
  struct statvfs vfs;
  if (::statvfs(dir.c_str(), &vfs) != 0) return Status::Ok();  // unknown: not refused
  uint64_t avail = uint64_t{vfs.f_bavail} * vfs.f_frsize;
  struct stat st;
  if (::lstat((dir + "/blocks.dat").c_str(), &st) == 0 && S_ISREG(st.st_mode))
    avail += static_cast<uint64_t>(st.st_blocks) * 512;
  if (capacity <= avail) return Status::Ok();
  return Status::ResourceExhausted("a disk tier of " + std::to_string(capacity >> 20) + " MiB does not fit in " + dir +
                                   " (" + std::to_string(avail >> 20) + " MiB free); lower --disk (0 turns it off)");
}

}  // namespace

Result<std::unique_ptr<DiskTier>> DiskTier::Open(const Options& o,
                                                 std::unique_ptr<BlockFile> file) {
  if (o.payload_capacity == 0) return Status::InvalidArgument("disk tier: zero payload size");
  std::unique_ptr<DiskTier> t(new DiskTier());
  t->opt_ = o;
  t->stride_ = round_up(sizeof(DiskSlotHeader) + o.payload_capacity, 4096);
  if (!file) {
    RETURN_IF_ERROR(prepare_spill_dir(o.dir));
    RETURN_IF_ERROR(check_free_space(o.dir, o.capacity_bytes));
    ASSIGN_OR_RETURN(file, open_posix_block_file(o.dir + "/blocks.dat"));
  }
  t->file_ = std::move(file);
  uint64_t count = o.capacity_bytes > kDiskHeaderBytes
                       ? (o.capacity_bytes - kDiskHeaderBytes) / t->stride_
                       : 0;
  count = std::min<uint64_t>(count, 0xfffffff0u);
  t->entries_.resize(count);
  t->pool_ = EvictionPool(std::clamp<size_t>(count / 32, 1, 1024));
  t->index_.reserve(count * 2);

  // An existing, compatible file keeps its blocks; anything else is reformatted.
  DiskFileHeader h{};
  ASSIGN_OR_RETURN(uint64_t size, t->file_->size());
  bool compatible = false;
  if (size >= kDiskHeaderBytes && t->file_->read_at(&h, sizeof(h), 0).ok()) {
    compatible = std::memcmp(h.magic, kDiskMagic, sizeof(h.magic)) == 0 &&
                 h.version == kDiskFormatVersion && h.checksum == header_checksum(h) &&
                 h.stride == t->stride_ && h.payload_capacity == o.payload_capacity;
  }
  if (!compatible) {
    if (size > 0) {
      spdlog::warn("disk tier {}: unrecognised or incompatible file, starting empty", o.dir);
    }
    RETURN_IF_ERROR(t->format(count));
    t->scan_.reformatted = true;
  } else {
    uint64_t old_count = h.slot_count;
    if (old_count != count) RETURN_IF_ERROR(t->write_file_header(count));
    RETURN_IF_ERROR(t->scan(std::min(old_count, count)));
  }
  for (uint32_t i = static_cast<uint32_t>(count); i-- > 0;) {
    if (t->entries_[i].state == State::kFree) t->free_.push_back(i);
  }
  t->writable_ = count > 0;
  return t;
}

DiskTier::~DiskTier() = default;

Status DiskTier::write_file_header(uint64_t slot_count) {
  DiskFileHeader h{};
  std::memcpy(h.magic, kDiskMagic, sizeof(h.magic));
  h.version = kDiskFormatVersion;
  h.header_bytes = kDiskHeaderBytes;
  h.stride = stride_;
  h.payload_capacity = opt_.payload_capacity;
  h.slot_count = slot_count;
  h.checksum = header_checksum(h);
  RETURN_IF_ERROR(file_->resize(kDiskHeaderBytes + slot_count * stride_));
  return file_->write_at(&h, sizeof(h), nullptr, 0, 0);
}

Status DiskTier::format(uint64_t slot_count) {
  RETURN_IF_ERROR(file_->resize(0));  // drops every old block
  return write_file_header(slot_count);
}

Status DiskTier::scan(uint64_t slots) {
  uint64_t max_seq = 0;
  for (uint32_t i = 0; i < slots; ++i) {
    DiskSlotHeader sh;
    Status s = file_->read_at(&sh, sizeof(sh), slot_offset(i));
    if (!s.ok() || sh.magic != kDiskSlotMagic) continue;  // never written or freed
    if (sh.header_xxh64 != slot_header_checksum(sh) || sh.payload_bytes == 0 ||
        sh.payload_bytes > opt_.payload_capacity || sh.reserved != 0) {
      ++scan_.bad_headers;
      continue;
    }
    Key k{sh.fingerprint, sh.node};
    auto it = index_.find(k);
    if (it != index_.end()) {
      ++scan_.duplicates;
      Entry& other = entries_[it->second];
      if (other.sequence > sh.sequence) continue;
      other.state = State::kFree;  // the older copy
      --valid_;
    }
    Entry& e = entries_[i];
    e.fingerprint = sh.fingerprint;
    e.node = NodeId(sh.node);
    e.lfu = sh.lfu;
    e.sequence = sh.sequence;
    e.bytes = sh.payload_bytes;
    e.state = State::kValid;
    e.last_visit = ++visit_clock_;
    index_[k] = i;
    ++valid_;
    max_seq = std::max(max_seq, sh.sequence);
  }
  sequence_.store(max_seq + 1);
  scan_.valid = valid_;
  return Status::Ok();
}

uint32_t DiskTier::find(uint64_t fingerprint, NodeId node) const {
  auto it = index_.find(Key{fingerprint, node.raw()});
  if (it == index_.end() || entries_[it->second].state != State::kValid) return kNoSlot;
  return it->second;
}

std::optional<uint32_t> DiskTier::pick_victim(uint32_t now) {
  auto valid = [this](const EvictionPool::Candidate& c) {
    const Entry& e = entries_[c.index];
    return e.stamp == c.stamp && e.state == State::kValid && e.readers == 0;
  };
  for (int round = 0; round < 2; ++round) {
    if (auto c = pool_.pop(valid)) return c->index;
    if (round == 0) {
      pool_.refill([this, now](auto&& emit) {
        for (uint32_t i = 0; i < entries_.size(); ++i) {
          const Entry& e = entries_[i];
          if (e.state != State::kValid || e.readers != 0) continue;
          emit(EvictionPool::Candidate{lfu_rank(e.lfu, now), e.last_visit, i, e.stamp});
        }
      });
    }
  }
  return std::nullopt;
}

std::optional<uint32_t> DiskTier::reserve(uint64_t fingerprint, NodeId node, uint64_t lfu,
                                          uint32_t bytes, uint32_t now) {
  if (!writable_ || bytes == 0 || bytes > opt_.payload_capacity || entries_.empty()) {
    return std::nullopt;
  }
  Key k{fingerprint, node.raw()};
  if (index_.count(k)) return std::nullopt;  // on disk already, or being written
  uint32_t d;
  if (!free_.empty()) {
    d = free_.back();
    free_.pop_back();
  } else {
    auto v = pick_victim(now);
    if (!v) return std::nullopt;
    d = *v;
    Entry& old = entries_[d];
    index_.erase(Key{old.fingerprint, old.node.raw()});
    --valid_;
    ++evictions_;
  }
  Entry& e = entries_[d];
  e = Entry{};
  e.fingerprint = fingerprint;
  e.node = node;
  e.lfu = lfu;
  e.bytes = bytes;
  e.state = State::kWriting;
  e.last_visit = ++visit_clock_;
  ++e.stamp;
  index_[k] = d;
  return d;
}

void DiskTier::commit(uint32_t dslot, const Status& write_status) {
  Entry& e = entries_[dslot];
  if (write_status.ok()) {
    e.state = State::kValid;
    ++e.stamp;
    ++valid_;
    return;
  }
  ++write_errors_;
  index_.erase(Key{e.fingerprint, e.node.raw()});
  e.state = State::kFree;
  ++e.stamp;
  free_.push_back(dslot);
  if (writable_) {
    writable_ = false;
    spdlog::error("disk tier {}: {}; spilling is off until restart, serving goes on", opt_.dir,
                  write_status.ToString());
  }
}

void DiskTier::drop(uint32_t dslot) {
  Entry& e = entries_[dslot];
  if (e.state == State::kFree) return;
  if (e.state == State::kValid) --valid_;
  index_.erase(Key{e.fingerprint, e.node.raw()});
  e.state = State::kFree;
  ++e.stamp;
  free_.push_back(dslot);
  // Clear the header so that a restart does not find the bad copy again.
  DiskSlotHeader zero{};
  if (!file_->write_at(&zero, sizeof(zero), nullptr, 0, slot_offset(dslot)).ok()) {
    ++write_errors_;
  }
}

void DiskTier::end_read(uint32_t dslot, const Status& read_status) {
  Entry& e = entries_[dslot];
  --e.readers;
  ++e.stamp;
  e.last_visit = ++visit_clock_;
  if (read_status.ok()) return;
  if (read_status.IsCorruption()) {
    ++corrupt_reads_;
  } else {
    ++read_errors_;
  }
  spdlog::warn("disk tier: dropping {} ({})", e.node.ToString(), read_status.ToString());
  if (e.readers == 0) drop(dslot);
}

void DiskTier::update_lfu(uint32_t dslot, uint64_t lfu) {
  Entry& e = entries_[dslot];
  e.lfu = lfu;
  e.lfu_dirty = true;
  e.last_visit = ++visit_clock_;
  ++e.stamp;
}

Status DiskTier::write_block(uint32_t dslot, uint64_t fingerprint, NodeId node, uint64_t lfu,
                             const void* payload, uint32_t bytes) {
  DiskSlotHeader h{};
  h.magic = kDiskSlotMagic;
  h.fingerprint = fingerprint;
  h.node = node.raw();
  h.lfu = lfu;
  h.payload_xxh64 = XXH64(payload, bytes, 0);
  h.payload_bytes = bytes;
  h.sequence = sequence_.fetch_add(1);
  h.header_xxh64 = slot_header_checksum(h);
  return file_->write_at(&h, sizeof(h), payload, bytes, slot_offset(dslot));
}

Status DiskTier::read_block(uint32_t dslot, uint64_t fingerprint, NodeId node, void* out,
                            uint32_t bytes) const {
  DiskSlotHeader h;
  RETURN_IF_ERROR(file_->read_at(&h, sizeof(h), slot_offset(dslot)));
  if (h.magic != kDiskSlotMagic || h.header_xxh64 != slot_header_checksum(h)) {
    return Status::Corruption("disk slot " + std::to_string(dslot) + ": bad header checksum");
  }
  if (h.fingerprint != fingerprint || h.node != node.raw() || h.payload_bytes != bytes) {
    return Status::Corruption("disk slot " + std::to_string(dslot) + " holds another block");
  }
  RETURN_IF_ERROR(file_->read_at(out, bytes, slot_offset(dslot) + sizeof(h)));
  if (XXH64(out, bytes, 0) != h.payload_xxh64) {
    return Status::Corruption("disk slot " + std::to_string(dslot) + " (" + node.ToString() +
                              "): payload checksum mismatch");
  }
  return Status::Ok();
}

Status DiskTier::flush() {
  Status first;
  for (uint32_t i = 0; i < entries_.size(); ++i) {
    Entry& e = entries_[i];
    if (e.state != State::kValid || !e.lfu_dirty) continue;
    DiskSlotHeader h;
    Status s = file_->read_at(&h, sizeof(h), slot_offset(i));
    if (s.ok() && h.magic == kDiskSlotMagic && h.header_xxh64 == slot_header_checksum(h)) {
      h.lfu = e.lfu;
      h.header_xxh64 = slot_header_checksum(h);
      s = file_->write_at(&h, sizeof(h), nullptr, 0, slot_offset(i));
    }
    if (!s.ok() && first.ok()) first = s;
    e.lfu_dirty = false;
  }
  Status s = file_->sync();
  return first.ok() ? s : first;
}

}  // namespace voltree::daemon
