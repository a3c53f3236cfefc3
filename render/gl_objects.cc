#include "render/gl_objects.h"

#include <cstdio>

#include "render/shader_sources.h"

namespace voltree::render {

namespace detail {
void delete_texture(GLuint id) { glDeleteTextures(1, &id); }
void delete_buffer(GLuint id) { glDeleteBuffers(1, &id); }
void delete_framebuffer(GLuint id) { glDeleteFramebuffers(1, &id); }
void delete_vertex_array(GLuint id) { glDeleteVertexArrays(1, &id); }
void delete_program(GLuint id) { glDeleteProgram(id); }
}  // namespace detail

Texture make_texture(GLenum target) {
  GLuint id = 0;
  glCreateTextures(target, 1, &id);
  return Texture(id);
}
Buffer make_buffer() {
  GLuint id = 0;
  glCreateBuffers(1, &id);
  return Buffer(id);
}
Framebuffer make_framebuffer() {
  GLuint id = 0;
  glCreateFramebuffers(1, &id);
  return Framebuffer(id);
}
VertexArray make_vertex_array() {
  GLuint id = 0;
  glCreateVertexArrays(1, &id);
  return VertexArray(id);
}

Status check_gl(const char* what) {
  GLenum first = glGetError();
  if (first == GL_NO_ERROR) return Status::Ok();
  while (glGetError() != GL_NO_ERROR) {
  }
  const char* name = "GL error";
  switch (first) {
    case GL_INVALID_ENUM: name = "GL_INVALID_ENUM"; break;
    case GL_INVALID_VALUE: name = "GL_INVALID_VALUE"; break;
    case GL_INVALID_OPERATION: name = "GL_INVALID_OPERATION"; break;
    case GL_INVALID_FRAMEBUFFER_OPERATION: name = "GL_INVALID_FRAMEBUFFER_OPERATION"; break;
    case GL_OUT_OF_MEMORY:
      return Status::ResourceExhausted(std::string(what) + ": GL_OUT_OF_MEMORY");
    default: break;
  }
  char buf[64];
  std::snprintf(buf, sizeof buf, "%s (0x%x)", name, first);
  return Status::Internal(std::string(what) + ": " + buf);
}

Result<std::string> preprocess_shader(std::string_view name, const std::vector<std::string>& defines) {
  std::optional<std::string_view> src = shader_source(name);
  if (!src) return Status::NotFound("no embedded shader '" + std::string(name) + "'");
  std::string out;
  out.reserve(src->size() + 256);
  size_t pos = 0;
  bool version_seen = false;
  while (pos < src->size()) {
    size_t end = src->find('\n', pos);
    if (end == std::string_view::npos) end = src->size();
    std::string_view line = src->substr(pos, end - pos);
    pos = end + 1;
    if (line.starts_with("#include \"")) {
      const size_t close = line.find('"', 10);
      std::string_view inc = line.substr(10, close == std::string_view::npos ? 0 : close - 10);
      std::optional<std::string_view> body = shader_source(inc);
      if (!body) {
        return Status::NotFound("shader '" + std::string(name) + "' includes '" +
                                std::string(inc) + "', which is not embedded");
      }
      out.append(*body);
      out.push_back('\n');
      continue;
    }
    out.append(line);
    out.push_back('\n');
    if (!version_seen && line.starts_with("#version")) {
      version_seen = true;
      for (const std::string& d : defines) out += "#define " + d + "\n";
    }
  }
  return out;
}

namespace {

std::string shader_log(GLuint shader) {
  GLint len = 0;
  glGetShaderiv(shader, GL_INFO_LOG_LENGTH, &len);
  std::string log(static_cast<size_t>(len > 0 ? len : 0), '\0');
  if (len > 0) glGetShaderInfoLog(shader, len, nullptr, log.data());
  while (!log.empty() && (log.back() == '\0' || log.back() == '\n')) log.pop_back();
  return log;
}

std::string program_log(GLuint program) {
  GLint len = 0;
  glGetProgramiv(program, GL_INFO_LOG_LENGTH, &len);
  std::string log(static_cast<size_t>(len > 0 ? len : 0), '\0');
  if (len > 0) glGetProgramInfoLog(program, len, nullptr, log.data());
  while (!log.empty() && (log.back() == '\0' || log.back() == '\n')) log.pop_back();
  return log;
}

struct Source {
  GLenum type;
  std::string label;
  std::string text;
};

Result<ProgramName> compile_and_link(const std::vector<Source>& sources, const std::string& label) {
  ProgramName program(glCreateProgram());
  std::vector<GLuint> shaders;
  auto cleanup = [&]() {
    for (GLuint s : shaders) glDeleteShader(s);
  };
  for (const Source& s : sources) {
    GLuint sh = glCreateShader(s.type);
    shaders.push_back(sh);
    const char* text = s.text.c_str();
    glShaderSource(sh, 1, &text, nullptr);
    glCompileShader(sh);
    GLint ok = 0;
    glGetShaderiv(sh, GL_COMPILE_STATUS, &ok);
    if (!ok) {
      std::string log = shader_log(sh);
      cleanup();
      return Status::InvalidArgument("shader " + s.label + " does not compile:\n" + log);
    }
    glAttachShader(program.get(), sh);
  }
  glLinkProgram(program.get());
  GLint ok = 0;
  glGetProgramiv(program.get(), GL_LINK_STATUS, &ok);
  cleanup();
  if (!ok) {
    return Status::InvalidArgument("program " + label + " does not link:\n" +
                                   program_log(program.get()));
  }
  RETURN_IF_ERROR(check_gl(("building program " + label).c_str()));
  return program;
}

}  // namespace

Result<Program> Program::Build(const std::vector<Stage>& stages,
                               const std::vector<std::string>& defines) {
  std::vector<Source> sources;
  std::string label;
  for (const Stage& st : stages) {
    ASSIGN_OR_RETURN(std::string text, preprocess_shader(st.name, defines));
    sources.push_back({st.type, st.name, std::move(text)});
    label += (label.empty() ? "" : "+") + st.name;
  }
  ASSIGN_OR_RETURN(ProgramName name, compile_and_link(sources, label));
  Program p;
  p.program_ = std::move(name);
  return p;
}

Result<Program> Program::BuildFromSource(
    const std::vector<std::pair<GLenum, std::string>>& sources, const std::string& label) {
  std::vector<Source> s;
  for (const auto& [type, text] : sources) s.push_back({type, label, text});
  ASSIGN_OR_RETURN(ProgramName name, compile_and_link(s, label));
  Program p;
  p.program_ = std::move(name);
  return p;
}

}  // namespace voltree::render
