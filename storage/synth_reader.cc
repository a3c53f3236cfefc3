// The synth:KIND:WxHxD import source (synth.h): the generator behind a VolumeReader.
#include <algorithm>
#include <condition_variable>
#include <cstring>
#include <mutex>
#include <thread>
#include <vector>

#include "storage/synth.h"

namespace voltree {

Status parse_synth_spec(std::string_view spec, SynthOptions* options) {
  const std::string syntax = "expected synth:KIND:WxHxD with KIND rm, noise or marschner-lobb (e.g. synth:rm:512x512x512)";
  if (!is_synth_spec(spec)) return Status::InvalidArgument("'" + std::string(spec) + "': " + syntax);
  std::string_view rest = spec.substr(kSynthSpecPrefix.size());
  const size_t colon = rest.find(':');
  if (colon == std::string_view::npos) return Status::InvalidArgument("'" + std::string(spec) + "': no dims; " + syntax);
  const std::string_view kind = rest.substr(0, colon), dims = rest.substr(colon + 1);
  auto k = parse_synth_kind(kind);
  if (!k) return Status::InvalidArgument("'" + std::string(spec) + "': unknown KIND '" + std::string(kind) + "'; " + syntax);
  auto d = parse_dims(dims);
  if (!d || d->x < 1 || d->y < 1 || d->z < 1)
    return Status::InvalidArgument("'" + std::string(spec) + "': dims '" + std::string(dims) + "' are not WxHxD; " + syntax);
  options->kind = *k;
  options->dims = *d;
  return Status::Ok();
}

namespace {

// Generates plane ranges with long-lived threads (the generator keeps its scratch per
// thread). run() splits [z0, z0 + nz) into one contiguous share per thread, the calling
// thread taking the first, and returns when every share is written.
class PlanePool {
 public:
  PlanePool(const SynthVolume* volume, int threads) : volume_(volume) {
    for (int t = 1; t < threads; ++t) workers_.emplace_back([this, t] { serve(t); });
  }
  ~PlanePool() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stop_ = true;
    }
    wake_.notify_all();
    for (auto& w : workers_) w.join();
  }
  int threads() const { return static_cast<int>(workers_.size()) + 1; }

  void run(int64_t z0, int64_t nz, char* out, size_t plane_bytes) {
    {
      std::lock_guard<std::mutex> lock(mu_);
      job_ = {z0, nz, out, plane_bytes};
      pending_ = static_cast<int>(workers_.size());
      ++generation_;
    }
    wake_.notify_all();
    generate_share(0);
    std::unique_lock<std::mutex> lock(mu_);
    done_.wait(lock, [&] { return pending_ == 0; });
  }

 private:
  struct Job {
    int64_t z0 = 0, nz = 0;
    char* out = nullptr;
    size_t plane_bytes = 0;
  };
  void generate_share(int t) {
    const int n = threads();
    const int64_t lo = job_.nz * t / n, hi = job_.nz * (t + 1) / n;
    if (hi > lo) volume_->generate(job_.z0 + lo, hi - lo, job_.out + static_cast<size_t>(lo) * job_.plane_bytes);
  }
  void serve(int t) {
    uint64_t seen = 0;
    for (;;) {
      {
        std::unique_lock<std::mutex> lock(mu_);
        wake_.wait(lock, [&] { return stop_ || generation_ != seen; });
        if (stop_) return;
        seen = generation_;
      }
      generate_share(t);  // job_ is not written again until every share is done
      std::lock_guard<std::mutex> lock(mu_);
      if (--pending_ == 0) done_.notify_one();
    }
  }

  const SynthVolume* volume_;
  std::vector<std::thread> workers_;
  std::mutex mu_;
  std::condition_variable wake_, done_;
  Job job_;
  int pending_ = 0;
  uint64_t generation_ = 0;
  bool stop_ = false;
};

class SynthReader final : public VolumeReader {
 public:
  SynthReader(std::unique_ptr<SynthVolume> volume, int threads, Vec3 spacing)
      : volume_(std::move(volume)), pool_(volume_.get(), threads) {
    const SynthOptions& o = volume_->options();
    info_.dims = o.dims;
    info_.dtype = o.dtype;
    info_.spacing = spacing;
    info_.format = "synth";
    plane_bytes_ = static_cast<size_t>(o.dims.x * o.dims.y) * dtype_size(o.dtype);
  }
  const VolumeInfo& info() const override { return info_; }

  Status read_planes(int64_t z0, int64_t nz, void* out) override {
    if (z0 < 0 || nz < 0 || z0 + nz > info_.dims.z)
      return Status::InvalidArgument("synth: planes " + std::to_string(z0) + "+" + std::to_string(nz) +
                                     " outside the volume's " + std::to_string(info_.dims.z));
    char* dst = static_cast<char*>(out);
    // Served from the batch generated ahead, as far as it reaches.
    while (nz > 0 && z0 >= batch_z0_ && z0 < batch_z0_ + batch_nz_) {
      const int64_t n = std::min(nz, batch_z0_ + batch_nz_ - z0);
      std::memcpy(dst, batch_.data() + static_cast<size_t>(z0 - batch_z0_) * plane_bytes_, static_cast<size_t>(n) * plane_bytes_);
      dst += static_cast<size_t>(n) * plane_bytes_;
      z0 += n;
      nz -= n;
    }
    if (nz == 0) return Status::Ok();
    if (nz >= pool_.threads()) {  // enough planes to keep every thread busy: straight into out
      pool_.run(z0, nz, dst, plane_bytes_);
      return Status::Ok();
    }
    // A small read (the import's first pass reads one plane at a time): a batch of one
    // plane per thread, or more when planes are small, so that every thread works.
    const int64_t per_thread = std::max<int64_t>(1, (int64_t{4} << 20) / static_cast<int64_t>(plane_bytes_));
    batch_nz_ = std::min(std::max(nz, per_thread * pool_.threads()), info_.dims.z - z0);
    batch_z0_ = z0;
    batch_.resize(static_cast<size_t>(batch_nz_) * plane_bytes_);
    pool_.run(batch_z0_, batch_nz_, batch_.data(), plane_bytes_);
    std::memcpy(dst, batch_.data(), static_cast<size_t>(nz) * plane_bytes_);
    return Status::Ok();
  }

 private:
  std::unique_ptr<SynthVolume> volume_;
  PlanePool pool_;
  VolumeInfo info_;
  size_t plane_bytes_ = 0;
  std::vector<char> batch_;
  int64_t batch_z0_ = 0, batch_nz_ = 0;
};

}  // namespace

Result<std::unique_ptr<VolumeReader>> open_synth_reader(const SynthOptions& options, int threads,
                                                        std::optional<Vec3> spacing) {
  ASSIGN_OR_RETURN(auto volume, SynthVolume::Create(options));
  if (threads <= 0) threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  threads = static_cast<int>(std::clamp<int64_t>(threads, 1, options.dims.z));
  return std::unique_ptr<VolumeReader>(new SynthReader(std::move(volume), threads, spacing.value_or(Vec3{1, 1, 1})));
}

}  // namespace voltree
