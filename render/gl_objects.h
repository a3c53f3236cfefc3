// Small owners of GL objects and the program builder. The only place (with gl_context.cc)
// where GL errors and shader logs are turned into a Status.
//
// REQUIRES for everything here: a current GlContext (gl_context.h) on the calling thread;
// objects must be destroyed while it is still alive and current.
#pragma once

#include <epoxy/gl.h>

#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "storage/status.h"

namespace voltree::render {

// A GL name with its delete function: textures, buffers, framebuffers, vertex arrays.
template <void (*Delete)(GLuint)>
class GlName {
 public:
  GlName() = default;
  explicit GlName(GLuint id) : id_(id) {}
  ~GlName() { reset(); }
  GlName(GlName&& o) noexcept : id_(std::exchange(o.id_, 0)) {}
  GlName& operator=(GlName&& o) noexcept {
    if (this != &o) {
      reset();
      id_ = std::exchange(o.id_, 0);
    }
    return *this;
  }
  GlName(const GlName&) = delete;
  GlName& operator=(const GlName&) = delete;

  GLuint get() const { return id_; }
  explicit operator bool() const { return id_ != 0; }
  void reset() {
    if (id_ != 0) Delete(id_);
    id_ = 0;
  }

 private:
  GLuint id_ = 0;
};

namespace detail {
void delete_texture(GLuint id);
void delete_buffer(GLuint id);
void delete_framebuffer(GLuint id);
void delete_vertex_array(GLuint id);
void delete_program(GLuint id);
}  // namespace detail

using Texture = GlName<detail::delete_texture>;
using Buffer = GlName<detail::delete_buffer>;
using Framebuffer = GlName<detail::delete_framebuffer>;
using VertexArray = GlName<detail::delete_vertex_array>;
using ProgramName = GlName<detail::delete_program>;

Texture make_texture(GLenum target);
Buffer make_buffer();
Framebuffer make_framebuffer();
VertexArray make_vertex_array();

// Ok, or Internal("<what>: GL_OUT_OF_MEMORY ...") for the first pending GL error; clears
// all pending errors. GL_OUT_OF_MEMORY becomes ResourceExhausted.
Status check_gl(const char* what);

// One linked program from embedded shaders (shader_sources.h).
class Program {
 public:
  struct Stage {
    GLenum type;          // GL_VERTEX_SHADER, GL_FRAGMENT_SHADER, GL_COMPUTE_SHADER, ...
    std::string name;     // embedded file name, e.g. "raycast.frag.glsl"
  };
  // Compiles and links. Lines `#include "x.glsl"` are replaced by the embedded x.glsl
  // (one level, no guards). `defines` are inserted after the #version line as
  // `#define NAME VALUE` ("NAME VALUE" strings). Errors: NotFound (no such embedded
  // shader), InvalidArgument (compile or link failed: the message holds the shader's name
  // and the driver's log).
  static Result<Program> Build(const std::vector<Stage>& stages,
                               const std::vector<std::string>& defines = {});
  // The same from source text (tests of the error path; shaders of the product are
  // always embedded files).
  static Result<Program> BuildFromSource(
      const std::vector<std::pair<GLenum, std::string>>& sources, const std::string& label);

  GLuint id() const { return program_.get(); }
  // -1 when the uniform is not active (GL ignores uploads to -1).
  GLint uniform(const char* name) const { return glGetUniformLocation(program_.get(), name); }

 private:
  ProgramName program_;
};

// Expands the one-level `#include "x.glsl"` lines of an embedded shader and inserts the
// defines. Errors: NotFound.
Result<std::string> preprocess_shader(std::string_view name, const std::vector<std::string>& defines);

}  // namespace voltree::render
