#version 450 core
// voltree view: the renderer's accumulation target (premultiplied RGBA32F, bottom row
// first) composited over the background, as Renderer::read_image does on the CPU, so the
// window shows the pixels a screenshot writes.
layout(binding = 0) uniform sampler2D u_frame;
uniform vec3 u_background;
out vec4 o_color;
void main() {
  const ivec2 size = textureSize(u_frame, 0);
  const ivec2 p = ivec2(gl_FragCoord.xy);
  if (p.x >= size.x || p.y >= size.y) {
    o_color = vec4(u_background, 1.0);
    return;
  }
  const vec4 c = texelFetch(u_frame, p, 0);
  o_color = vec4(clamp(c.rgb + (1.0 - c.a) * u_background, 0.0, 1.0), 1.0);
}
