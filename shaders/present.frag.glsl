#version 450 core
// voltree view: the renderer's accumulation target (premultiplied RGBA32F, bottom row
// first) composited over the background, as Renderer::read_image does on the CPU, so the
// window shows the pixels a screenshot writes. A frame drawn at a reduced scale while the
// camera moves (u_scale < 1: frame pixels per window pixel) is upscaled bilinearly (the
// premultiplied colour interpolates correctly).
layout(binding = 0) uniform sampler2D u_frame;
uniform vec3 u_background;
uniform vec2 u_scale;
out vec4 o_color;

vec4 texel(ivec2 p, ivec2 size) { return texelFetch(u_frame, clamp(p, ivec2(0), size - 1), 0); }

void main() {
  const ivec2 size = textureSize(u_frame, 0);
  vec4 c;
  if (u_scale == vec2(1.0)) {
    const ivec2 p = ivec2(gl_FragCoord.xy);
    if (p.x >= size.x || p.y >= size.y) {
      o_color = vec4(u_background, 1.0);
      return;
    }
    c = texelFetch(u_frame, p, 0);
  } else {
    const vec2 f = gl_FragCoord.xy * u_scale - 0.5;
    const ivec2 i = ivec2(floor(f));
    const vec2 w = f - floor(f);
    c = mix(mix(texel(i, size), texel(i + ivec2(1, 0), size), w.x),
            mix(texel(i + ivec2(0, 1), size), texel(i + ivec2(1, 1), size), w.x), w.y);
  }
  o_color = vec4(clamp(c.rgb + (1.0 - c.a) * u_background, 0.0, 1.0), 1.0);
}
