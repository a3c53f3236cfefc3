#include "render/gl_context.h"

#include <epoxy/egl.h>
#include <epoxy/gl.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <map>
#include <mutex>
#include <string_view>
#include <vector>

#include "storage/leak_check.h"

namespace voltree::render {

struct GlContext::Egl {
  EGLDisplay display = EGL_NO_DISPLAY;
  EGLContext context = EGL_NO_CONTEXT;
  EGLSurface surface = EGL_NO_SURFACE;
};

namespace {

// eglGetPlatformDisplay returns the same display for the same platform and device, and
// eglTerminate is not reference counted: contexts of one process share a display, and
// the last one to go terminates it.
std::mutex display_mutex;
std::map<EGLDisplay, int>& display_refs() {
  static std::map<EGLDisplay, int> refs;
  return refs;
}
void ref_display(EGLDisplay d) {
  std::lock_guard<std::mutex> lock(display_mutex);
  ++display_refs()[d];
}
void unref_display(EGLDisplay d) {
  std::lock_guard<std::mutex> lock(display_mutex);
  auto it = display_refs().find(d);
  if (it == display_refs().end()) return;
  if (--it->second == 0) {
    display_refs().erase(it);
    eglTerminate(d);
  }
}

std::string egl_error_name(EGLint e) {
  switch (e) {
    case EGL_SUCCESS: return "EGL_SUCCESS";
    case EGL_NOT_INITIALIZED: return "EGL_NOT_INITIALIZED";
    case EGL_BAD_ACCESS: return "EGL_BAD_ACCESS";
    case EGL_BAD_ALLOC: return "EGL_BAD_ALLOC";
    case EGL_BAD_ATTRIBUTE: return "EGL_BAD_ATTRIBUTE";
    case EGL_BAD_CONFIG: return "EGL_BAD_CONFIG";
    case EGL_BAD_CONTEXT: return "EGL_BAD_CONTEXT";
    case EGL_BAD_DISPLAY: return "EGL_BAD_DISPLAY";
    case EGL_BAD_MATCH: return "EGL_BAD_MATCH";
    case EGL_BAD_PARAMETER: return "EGL_BAD_PARAMETER";
    case EGL_BAD_SURFACE: return "EGL_BAD_SURFACE";
    default: {
      char buf[32];
      std::snprintf(buf, sizeof buf, "EGL error 0x%x", e);
      return buf;
    }
  }
}

bool has_extension(const char* list, std::string_view name) {
  if (list == nullptr) return false;
  std::string_view s(list);
  size_t pos = 0;
  while (pos < s.size()) {
    size_t end = s.find(' ', pos);
    if (end == std::string_view::npos) end = s.size();
    if (s.substr(pos, end - pos) == name) return true;
    pos = end + 1;
  }
  return false;
}

// The EGL devices, NVIDIA ones first (they expose EGL_NV_device_cuda).
std::vector<EGLDeviceEXT> enumerate_devices(bool* nvidia_first) {
  *nvidia_first = false;
  const char* client = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  if (!has_extension(client, "EGL_EXT_device_enumeration") &&
      !has_extension(client, "EGL_EXT_device_base")) {
    return {};
  }
  EGLint n = 0;
  if (!eglQueryDevicesEXT(0, nullptr, &n) || n <= 0) return {};
  std::vector<EGLDeviceEXT> devices(static_cast<size_t>(n));
  if (!eglQueryDevicesEXT(n, devices.data(), &n)) return {};
  devices.resize(static_cast<size_t>(n));
  std::vector<EGLDeviceEXT> nvidia, other;
  for (EGLDeviceEXT d : devices) {
    const char* ext = eglQueryDeviceStringEXT(d, EGL_EXTENSIONS);
    (has_extension(ext, "EGL_NV_device_cuda") ? nvidia : other).push_back(d);
  }
  *nvidia_first = !nvidia.empty();
  nvidia.insert(nvidia.end(), other.begin(), other.end());
  return nvidia;
}

ContextOptions::Platform platform_from_env(ContextOptions::Platform p) {
  if (p != ContextOptions::Platform::kAuto) return p;
  const char* env = std::getenv("VOLTREE_EGL_PLATFORM");
  if (env == nullptr) return p;
  if (!std::strcmp(env, "surfaceless")) return ContextOptions::Platform::kSurfaceless;
  if (!std::strcmp(env, "device")) return ContextOptions::Platform::kDevice;
  return p;
}

// Opens and initialises an EGL display on the chosen platform.
Status open_display(ContextOptions::Platform platform, EGLDisplay* out, std::string* name) {
  const char* client = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  if (client == nullptr) {
    return Status::Unavailable("EGL has no client extensions (no EGL 1.5 / EGL_EXT_client_extensions): "
                               "is libEGL (glvnd) with a vendor library installed?");
  }
  const bool have_surfaceless = has_extension(client, "EGL_MESA_platform_surfaceless");
  const bool have_device = has_extension(client, "EGL_EXT_platform_device");
  bool nvidia = false;
  std::vector<EGLDeviceEXT> devices = have_device ? enumerate_devices(&nvidia) : std::vector<EGLDeviceEXT>{};

  std::vector<std::string> tried;
  auto try_device = [&]() -> bool {
    for (EGLDeviceEXT d : devices) {
      EGLDisplay dpy = eglGetPlatformDisplayEXT(EGL_PLATFORM_DEVICE_EXT, d, nullptr);
      EGLint major = 0, minor = 0;
      if (dpy != EGL_NO_DISPLAY && eglInitialize(dpy, &major, &minor)) {
        *out = dpy;
        *name = "device";
        return true;
      }
      tried.push_back("device: " + egl_error_name(eglGetError()));
    }
    if (devices.empty()) tried.push_back(have_device ? "device: no EGL devices" : "device: no EGL_EXT_platform_device");
    return false;
  };
  auto try_surfaceless = [&]() -> bool {
    if (!have_surfaceless) {
      tried.push_back("surfaceless: no EGL_MESA_platform_surfaceless");
      return false;
    }
    EGLDisplay dpy = eglGetPlatformDisplayEXT(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, nullptr);
    EGLint major = 0, minor = 0;
    if (dpy != EGL_NO_DISPLAY && eglInitialize(dpy, &major, &minor)) {
      *out = dpy;
      *name = "surfaceless";
      return true;
    }
    tried.push_back("surfaceless: " + egl_error_name(eglGetError()));
    return false;
  };

  bool ok = false;
  switch (platform) {
    case ContextOptions::Platform::kSurfaceless: ok = try_surfaceless(); break;
    case ContextOptions::Platform::kDevice: ok = try_device(); break;
    case ContextOptions::Platform::kAuto:
      // The NVIDIA driver has no surfaceless platform; Mesa's surfaceless is the plainest
      // headless path elsewhere. Any other device is the last resort.
      ok = (nvidia && try_device()) || try_surfaceless() || (!nvidia && try_device());
      break;
  }
  if (ok) return Status::Ok();
  std::string msg = "no headless EGL display could be opened (";
  for (size_t i = 0; i < tried.size(); ++i) msg += (i ? "; " : "") + tried[i];
  msg += "); install Mesa's EGL (libegl-mesa0, libgl1-mesa-dri) or the NVIDIA driver";
  return Status::Unavailable(msg);
}

void debug_callback(GLenum, GLenum type, GLuint, GLenum severity, GLsizei, const GLchar* message,
                    const void*) {
  if (severity == GL_DEBUG_SEVERITY_NOTIFICATION) return;
  std::fprintf(stderr, "GL debug (type 0x%x): %s\n", type, message);
}

}  // namespace

GlContext::~GlContext() {
  if (egl_ && egl_->display != EGL_NO_DISPLAY) {
    // Release only this context: another one may be current on this thread.
    if (egl_->context != EGL_NO_CONTEXT && eglGetCurrentContext() == egl_->context) {
      eglMakeCurrent(egl_->display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
    }
    if (egl_->surface != EGL_NO_SURFACE) eglDestroySurface(egl_->display, egl_->surface);
    if (egl_->context != EGL_NO_CONTEXT) eglDestroyContext(egl_->display, egl_->context);
    unref_display(egl_->display);
  }
}

Result<std::unique_ptr<GlContext>> GlContext::Create(const ContextOptions& options) {
  // A failed creation leaves the thread's current context as it found it.
  struct Restore {
    EGLDisplay d = eglGetCurrentDisplay();
    EGLSurface draw = eglGetCurrentSurface(EGL_DRAW), read = eglGetCurrentSurface(EGL_READ);
    EGLContext c = eglGetCurrentContext();
    bool armed = true;
    ~Restore() {
      if (armed && c != EGL_NO_CONTEXT) eglMakeCurrent(d, draw, read, c);
    }
  } restore;
  // Mesa keeps allocations to exit from code LeakSanitizer cannot name ("<unknown
  // module>": llvmpipe), so a process that draws is checked for leaks up to here.
  check_leaks_now_and_not_at_exit();
  Result<std::unique_ptr<GlContext>> r = CreateImpl(options);
  restore.armed = !r.ok();
  return r;
}

Result<std::unique_ptr<GlContext>> GlContext::CreateImpl(const ContextOptions& options) {
  std::unique_ptr<GlContext> ctx(new GlContext());
  ctx->egl_ = std::make_unique<Egl>();
  Egl& e = *ctx->egl_;
  RETURN_IF_ERROR(open_display(platform_from_env(options.platform), &e.display, &ctx->platform_));
  ref_display(e.display);

  if (!eglBindAPI(EGL_OPENGL_API)) {
    return Status::Unsupported("EGL display (" + ctx->platform_ + ") offers no desktop OpenGL: " +
                               egl_error_name(eglGetError()));
  }
  const char* dpy_ext = eglQueryString(e.display, EGL_EXTENSIONS);
  const bool no_config = has_extension(dpy_ext, "EGL_KHR_no_config_context") ||
                         has_extension(dpy_ext, "EGL_MESA_configless_context");
  const bool surfaceless = has_extension(dpy_ext, "EGL_KHR_surfaceless_context");

  EGLConfig config = EGL_NO_CONFIG_KHR;
  if (!no_config || !surfaceless) {
    const EGLint attrs[] = {EGL_SURFACE_TYPE, EGL_PBUFFER_BIT, EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT,
                            EGL_RED_SIZE, 8, EGL_GREEN_SIZE, 8, EGL_BLUE_SIZE, 8, EGL_NONE};
    EGLint n = 0;
    if (!eglChooseConfig(e.display, attrs, &config, 1, &n) || n < 1) {
      return Status::Unsupported("EGL display (" + ctx->platform_ +
                                 ") has no config for desktop OpenGL with pbuffers");
    }
  }

  std::vector<EGLint> attrs = {EGL_CONTEXT_MAJOR_VERSION, options.major, EGL_CONTEXT_MINOR_VERSION,
                               options.minor, EGL_CONTEXT_OPENGL_PROFILE_MASK,
                               EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT};
  if (options.debug) attrs.insert(attrs.end(), {EGL_CONTEXT_OPENGL_DEBUG, EGL_TRUE});
  attrs.push_back(EGL_NONE);
  e.context = eglCreateContext(e.display, config, EGL_NO_CONTEXT, attrs.data());
  if (e.context == EGL_NO_CONTEXT) {
    const EGLint err = eglGetError();
    // Say what the driver does offer: a default context reports its version.
    std::string offered = "unknown";
    const EGLint plain[] = {EGL_NONE};
    EGLContext probe = eglCreateContext(e.display, config, EGL_NO_CONTEXT, plain);
    if (probe != EGL_NO_CONTEXT) {
      if (eglMakeCurrent(e.display, EGL_NO_SURFACE, EGL_NO_SURFACE, probe)) {
        const GLubyte* v = glGetString(GL_VERSION);
        const GLubyte* r = glGetString(GL_RENDERER);
        if (v) offered = std::string(reinterpret_cast<const char*>(v));
        if (r) offered += std::string(" on ") + reinterpret_cast<const char*>(r);
        eglMakeCurrent(e.display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
      }
      eglDestroyContext(e.display, probe);
    }
    return Status::Unsupported("OpenGL " + std::to_string(options.major) + "." +
                               std::to_string(options.minor) +
                               " core profile is not available through EGL (" + ctx->platform_ +
                               ", " + egl_error_name(err) + "); the driver offers: " + offered);
  }

  if (!surfaceless) {
    const EGLint pb[] = {EGL_WIDTH, 1, EGL_HEIGHT, 1, EGL_NONE};
    e.surface = eglCreatePbufferSurface(e.display, config, pb);
    if (e.surface == EGL_NO_SURFACE) {
      return Status::Internal("EGL: no surfaceless contexts and no pbuffer: " +
                              egl_error_name(eglGetError()));
    }
  }
  RETURN_IF_ERROR(ctx->make_current());

  const int gl = epoxy_gl_version();
  if (gl < options.major * 10 + options.minor) {
    return Status::Unsupported("EGL made a context of OpenGL " + std::to_string(gl / 10) + "." +
                               std::to_string(gl % 10) + ", not the " +
                               std::to_string(options.major) + "." +
                               std::to_string(options.minor) + " asked for");
  }
  ctx->read_context_facts();
  if (options.debug) {
    glEnable(GL_DEBUG_OUTPUT);
    glDebugMessageCallback(debug_callback, nullptr);
  }
  return ctx;
}

void GlContext::read_context_facts() {
  auto str = [](GLenum name) {
    const GLubyte* s = glGetString(name);
    return s ? std::string(reinterpret_cast<const char*>(s)) : std::string();
  };
  vendor_ = str(GL_VENDOR);
  renderer_ = str(GL_RENDERER);
  version_ = str(GL_VERSION);
  glGetIntegerv(GL_MAX_TEXTURE_SIZE, &max_texture_size_);
  glGetIntegerv(GL_MAX_3D_TEXTURE_SIZE, &max_3d_texture_size_);
}

Result<std::unique_ptr<GlContext>> GlContext::AdoptCurrent(const std::string& platform, int major,
                                                           int minor) {
  std::unique_ptr<GlContext> ctx(new GlContext());
  ctx->platform_ = platform;
  const int gl = epoxy_gl_version();
  if (gl < major * 10 + minor) {
    return Status::Unsupported("the window's context is OpenGL " + std::to_string(gl / 10) + "." +
                               std::to_string(gl % 10) + ", not the " + std::to_string(major) +
                               "." + std::to_string(minor) + " core profile the renderer needs");
  }
  ctx->read_context_facts();
  return ctx;
}

Status GlContext::make_current() {
  if (!egl_) return Status::Ok();  // adopted: the window's owner makes it current
  if (!eglMakeCurrent(egl_->display, egl_->surface, egl_->surface, egl_->context)) {
    return Status::Internal("eglMakeCurrent failed: " + egl_error_name(eglGetError()));
  }
  return Status::Ok();
}

int64_t GlContext::free_video_memory_bytes() const {
  // Both extensions report KiB. Neither enum is in every header epoxy ships, so by value.
  constexpr GLenum kNvxCurrentAvailableVidmem = 0x9049;  // GL_GPU_MEMORY_INFO_CURRENT_AVAILABLE_VIDMEM_NVX
  constexpr GLenum kAtiTextureFreeMemory = 0x87FC;       // GL_TEXTURE_FREE_MEMORY_ATI
  GLint kib[4] = {0, 0, 0, 0};
  if (epoxy_has_gl_extension("GL_NVX_gpu_memory_info")) {
    glGetIntegerv(kNvxCurrentAvailableVidmem, kib);
  } else if (epoxy_has_gl_extension("GL_ATI_meminfo")) {
    glGetIntegerv(kAtiTextureFreeMemory, kib);  // [0]: total free in the pool
  }
  while (glGetError() != GL_NO_ERROR) {
  }
  return kib[0] > 0 ? int64_t{kib[0]} << 10 : 0;
}

bool GlContext::is_software() const {
  return renderer_.find("llvmpipe") != std::string::npos ||
         renderer_.find("softpipe") != std::string::npos;
}

}  // namespace voltree::render
