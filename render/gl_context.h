// GlContext: a headless OpenGL 4.5 core context through EGL, with no window system.
//
// Platform choice (ContextOptions::platform, or $VOLTREE_EGL_PLATFORM = "surfaceless" |
// "device" | "auto"):
//   auto        an NVIDIA EGL device when one is enumerated (EGL_EXT_platform_device; the
//               proprietary driver has no surfaceless platform), else Mesa's surfaceless
//               platform (EGL_MESA_platform_surfaceless: llvmpipe or a DRI driver), else
//               the first EGL device of any vendor.
//   surfaceless Mesa's surfaceless platform only.
//   device      the first EGL device (an NVIDIA one first), e.g. Mesa's software device.
// The context draws into framebuffer objects only: it is made current with no surface
// (EGL_KHR_surfaceless_context) or, where that is missing, with a 1x1 pbuffer.
//
// Every EGL failure is turned into a Status here (and only here): no EGL display, no GL 4.5
// core profile (the message names the version the driver offers), no usable config.
//
// Thread-safety: a context is current on the thread that created it; use it, and every GL
// object made with it, from that thread only. Destroy GL objects before the context.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "storage/status.h"

namespace voltree::render {

struct ContextOptions {
  enum class Platform { kAuto, kSurfaceless, kDevice };
  // kAuto may be overridden by $VOLTREE_EGL_PLATFORM.
  Platform platform = Platform::kAuto;
  // The GL version asked for (core profile). The renderer needs 4.5.
  int major = 4, minor = 5;
  // GL_KHR_debug output to stderr (slow; for debugging shaders).
  bool debug = false;
};

class GlContext {
 public:
  ~GlContext();
  GlContext(const GlContext&) = delete;
  GlContext& operator=(const GlContext&) = delete;

  // Creates the context and makes it current on this thread. Errors: Unavailable (no EGL
  // display or device, EGL initialisation failed), Unsupported (the GL version or the core
  // profile is not offered; the message says what is), Internal (other EGL failures).
  static Result<std::unique_ptr<GlContext>> Create(const ContextOptions& options = {});

  // Wraps the context that is current on this thread, made by someone else (a window
  // system: `voltree view`'s GLFW window); it owns nothing and make_current() is the
  // owner's business (a no-op here). `platform`: what platform() reports ("glx", "egl-x11").
  // Errors: Unsupported when no context is current or it offers less than major.minor.
  static Result<std::unique_ptr<GlContext>> AdoptCurrent(const std::string& platform,
                                                         int major = 4, int minor = 5);

  // Makes the context current on the calling thread again.
  Status make_current();

  // "surfaceless" or "device" (or the adopter's name).
  const std::string& platform() const { return platform_; }
  // GL_VENDOR, GL_RENDERER and GL_VERSION as the driver reports them.
  const std::string& vendor() const { return vendor_; }
  const std::string& renderer() const { return renderer_; }
  const std::string& version() const { return version_; }
  // True for Mesa's software rasterisers (llvmpipe, softpipe).
  bool is_software() const;

  // Driver limits the renderer checks against.
  int max_texture_size() const { return max_texture_size_; }
  int max_3d_texture_size() const { return max_3d_texture_size_; }
  // The video memory free now, in bytes, where the driver says (GL_NVX_gpu_memory_info:
  // current available; GL_ATI_meminfo: free texture memory); 0 where it does not (llvmpipe,
  // and drivers with neither extension). Asked at every call: it changes as others allocate.
  int64_t free_video_memory_bytes() const;

 private:
  GlContext() = default;
  // Vendor, renderer, version and texture limits of the current context.
  void read_context_facts();
  static Result<std::unique_ptr<GlContext>> CreateImpl(const ContextOptions& options);
  struct Egl;
  std::unique_ptr<Egl> egl_;
  std::string platform_, vendor_, renderer_, version_;
  int max_texture_size_ = 0, max_3d_texture_size_ = 0;
};

}  // namespace voltree::render
