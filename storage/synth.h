// Procedural test volumes of any size, with structure at every scale, generated plane by
// plane so that a volume far larger than memory is written in bounded memory.
//
//   rm              a Richtmyer–Meshkov-like mixing layer: heavy fluid below, light above
//                   (z is the shock direction), separated by an interface perturbed by
//                   multi-octave bubbles and spikes, with fine turbulent detail and partial
//                   mixing inside a thin layer. Away from the layer the two plateaus are
//                   exactly constant, as in the paper's RMI data set (many empty blocks).
//   noise           multi-octave value noise (fBm, Hurst 0.7) over the whole volume, from
//                   half the largest side down to one voxel: dense detail everywhere.
//   marschner-lobb  the Marschner–Lobb test signal (f_M = 6, alpha = 0.25) on [-1,1]^3.
//
// Values are a field f in [0,1] mapped to the type: u8 round(255 f), u16 round(65535 f),
// i16 round(65535 f) - 32768, f32 f itself.
//
// Determinism: a voxel's value depends only on (kind, dims, seed, its coordinates), never
// on how the volume is cut into calls or threads, so the same command writes the same
// bytes on every run and every machine with the same binary.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <string_view>

#include "storage/status.h"
#include "storage/types.h"
#include "storage/volume_reader.h"

namespace voltree {

enum class SynthKind : uint8_t { kRm, kNoise, kMarschnerLobb };

// "rm", "noise", "marschner-lobb" (also "ml").
std::optional<SynthKind> parse_synth_kind(std::string_view s);
const char* synth_kind_name(SynthKind k);

struct SynthOptions {
  SynthKind kind = SynthKind::kRm;
  Dims3 dims;                      // any sizes >= 1
  DataType dtype = DataType::kU8;
  uint64_t seed = 1;
};

class SynthVolume {
 public:
  // InvalidArgument for dims < 1 or over 2^31 per side.
  static Result<std::unique_ptr<SynthVolume>> Create(const SynthOptions& options);
  ~SynthVolume();
  SynthVolume(const SynthVolume&) = delete;
  SynthVolume& operator=(const SynthVolume&) = delete;

  const SynthOptions& options() const;

  // Fills planes [z0, z0 + nz) into out (nz * dims.x * dims.y values of the type, x
  // fastest, host byte order). REQUIRES: 0 <= z0, z0 + nz <= dims.z.
  // Thread-safe: calls may run concurrently. Scratch memory (about three planes of floats)
  // is kept per calling thread and reused, so call from long-lived threads.
  void generate(int64_t z0, int64_t nz, void* out) const;

  struct Impl;

 private:
  explicit SynthVolume(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

struct SynthWriteOptions {
  int threads = 0;                        // generator threads; 0 = all hardware threads
  int64_t batch_bytes = int64_t{4} << 20;  // target output bytes per thread per batch
  // Called on the writing thread after each batch is written: (planes done, planes total).
  std::function<void(int64_t, int64_t)> progress;
};

struct SynthOutput {
  std::string raw_path;   // the voxels, headerless, x fastest, little-endian
  std::string nhdr_path;  // NRRD detached header naming raw_path (opens with open_volume)
  int64_t bytes = 0;
  double seconds = 0;
};

// "dir/out.raw" -> "dir/out.nhdr" (any extension replaced; none: ".nhdr" appended).
std::string synth_nhdr_path(const std::string& raw_path);

// Writes the volume to raw_path and its NRRD sidecar. Streams: memory is two batches of
// planes plus per-thread scratch, whatever the volume's size. The raw file is written as
// raw_path + ".partial" and renamed when complete, the sidecar last, so an interrupted run
// never leaves a full-looking volume. Checks free disk space first (ResourceExhausted).
Result<SynthOutput> write_synth_volume(const SynthOptions& options, const std::string& raw_path,
                                       const SynthWriteOptions& write = {});

}  // namespace voltree

namespace voltree {

// `voltree import synth:KIND:WxHxD`: a procedural volume as an import source, no file on
// disk. "synth:rm:4096x4096x4096" (KIND as parse_synth_kind, dims as parse_dims).
constexpr std::string_view kSynthSpecPrefix = "synth:";
inline bool is_synth_spec(std::string_view input) { return input.substr(0, kSynthSpecPrefix.size()) == kSynthSpecPrefix; }
// Fills options->kind and options->dims from the spec (the type and seed are left as they
// are: they come from flags). InvalidArgument naming what is wrong and the syntax.
Status parse_synth_spec(std::string_view spec, SynthOptions* options);

// A VolumeReader over the generator: the planes voltree synth would write, bit for bit
// (the import of a synth:... spec equals the import of the written file). info(): format
// "synth", spacing 1x1x1 (the .nhdr voltree synth writes) unless `spacing` is given, no files. Planes are generated
// on demand by `threads` long-lived threads (0 = hardware threads; the calling thread is
// one of them), a read of fewer planes than threads generating a batch ahead that the
// next reads are served from. Memory: one batch of planes (when reads are smaller than the
// batch) plus each thread's scratch (about three planes of floats).
Result<std::unique_ptr<VolumeReader>> open_synth_reader(const SynthOptions& options, int threads = 0,
                                                        std::optional<Vec3> spacing = std::nullopt);

}  // namespace voltree
