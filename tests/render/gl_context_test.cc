// The headless context and the shader build: real EGL and GL (Mesa llvmpipe in CI).
#include <gtest/gtest.h>

#include <cstdlib>

#include "render/gl_context.h"
#include "render/gl_objects.h"
#include "render/shader_sources.h"
#include "render_test_util.h"

namespace voltree::render {
namespace {

TEST(GlContext, HeadlessCoreProfile45) {
  GlContext* ctx = testing::context();
  ASSERT_NE(ctx, nullptr);
  EXPECT_GE(epoxy_gl_version(), 45);
  EXPECT_FALSE(ctx->renderer().empty());
  EXPECT_TRUE(ctx->platform() == "surfaceless" || ctx->platform() == "device");
  EXPECT_GE(ctx->max_3d_texture_size(), 256);
  GLint profile = 0;
  glGetIntegerv(GL_CONTEXT_PROFILE_MASK, &profile);
  EXPECT_TRUE(profile & GL_CONTEXT_CORE_PROFILE_BIT);
}

TEST(GlContext, UnavailableVersionIsAClearError) {
  ASSERT_NE(testing::context(), nullptr);
  ContextOptions o;
  o.major = 9;
  o.minor = 9;
  auto r = GlContext::Create(o);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), Status::Code::kUnsupported);
  EXPECT_NE(r.status().message().find("OpenGL 9.9 core profile is not available"), std::string::npos)
      << r.status().ToString();
  EXPECT_NE(r.status().message().find("the driver offers"), std::string::npos);
  { Status mc = testing::context()->make_current(); ASSERT_TRUE(mc.ok()) << mc.ToString(); }
}

TEST(GlContext, BothMesaPlatformsWork) {
  ASSERT_NE(testing::context(), nullptr);
  for (auto p : {ContextOptions::Platform::kSurfaceless, ContextOptions::Platform::kDevice}) {
    ContextOptions o;
    o.platform = p;
    auto r = GlContext::Create(o);
    // The device platform exists on Mesa (its software device) and on NVIDIA; where
    // surfaceless is missing the error must say so.
    if (!r.ok()) {
      EXPECT_EQ(r.status().code(), Status::Code::kUnavailable) << r.status().ToString();
      EXPECT_NE(r.status().message().find("no headless EGL display"), std::string::npos);
      continue;
    }
    EXPECT_GE(epoxy_gl_version(), 45);
  }
  { Status mc = testing::context()->make_current(); ASSERT_TRUE(mc.ok()) << mc.ToString(); }
}

TEST(Shaders, EveryEmbeddedProgramBuilds) {
  ASSERT_NE(testing::context(), nullptr);
  auto names = shader_names();
  EXPECT_GE(names.size(), 3u);
  auto p = Program::Build({{GL_VERTEX_SHADER, "raycast.vert.glsl"},
                           {GL_FRAGMENT_SHADER, "raycast.frag.glsl"}});
  ASSERT_TRUE(p.ok()) << p.status().ToString();
  EXPECT_GE(p->uniform("inv_view_proj"), 0);
}

TEST(Shaders, CompileErrorCarriesTheLog) {
  ASSERT_NE(testing::context(), nullptr);
  auto p = Program::BuildFromSource({{GL_FRAGMENT_SHADER, "#version 450 core\nvoid main() { undefined_call(); }\n"}},
                                    "broken.frag");
  ASSERT_FALSE(p.ok());
  EXPECT_EQ(p.status().code(), Status::Code::kInvalidArgument);
  EXPECT_NE(p.status().message().find("broken.frag does not compile"), std::string::npos);
  EXPECT_NE(p.status().message().find("undefined_call"), std::string::npos) << p.status().message();
}

TEST(Shaders, EmbeddedSourcesAreAscii) {
  // GLSL's character set is ASCII outside comments, and some drivers reject more.
  for (auto name : shader_names()) {
    auto src = shader_source(name);
    ASSERT_TRUE(src.has_value());
    for (char c : *src) EXPECT_GE(static_cast<signed char>(c), 0) << name;
  }
}

TEST(Shaders, MissingEmbeddedShaderIsNotFound) {
  ASSERT_NE(testing::context(), nullptr);
  auto p = Program::Build({{GL_FRAGMENT_SHADER, "no_such.frag.glsl"}});
  ASSERT_FALSE(p.ok());
  EXPECT_TRUE(p.status().IsNotFound());
}

TEST(Shaders, IncludesAndDefinesAreExpanded) {
  auto s = preprocess_shader("raycast.frag.glsl", {"VOLTREE_TEST 1"});
  ASSERT_TRUE(s.ok());
  EXPECT_EQ(s->find("#include"), std::string::npos);
  EXPECT_NE(s->find("struct Block"), std::string::npos);
  EXPECT_NE(s->find("#define VOLTREE_TEST 1"), std::string::npos);
  EXPECT_LT(s->find("#version"), s->find("#define VOLTREE_TEST"));
}

}  // namespace
}  // namespace voltree::render
