#version 450 core
// Summed-area table, doubling method, input: the accumulated opacity quantised to uint
// (or an integer input copied) into the first ping-pong buffer.
layout(local_size_x = 8, local_size_y = 8) in;

layout(r32f, binding = 0) uniform readonly image2D u_alpha;
layout(std430, binding = 0) readonly buffer In { uint src[]; };
layout(std430, binding = 1) writeonly buffer Out { uint dst[]; };
uniform ivec2 u_size;
uniform int u_from_alpha;
uniform float u_scale;

void main() {
  ivec2 p = ivec2(gl_GlobalInvocationID.xy);
  if (p.x >= u_size.x || p.y >= u_size.y) return;
  int i = p.y * u_size.x + p.x;
  dst[i] = u_from_alpha != 0 ? uint(imageLoad(u_alpha, p).r * u_scale + 0.5) : src[i];
}
