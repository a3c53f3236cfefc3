#version 450 core
// Summed-area table, row-scan method, first pass: each invocation scans one row (prefix
// sums along x), reading either the accumulated opacity (quantised to uint by u_scale) or
// an integer input. Sums wrap modulo 2^32 (render/visibility.h says why that is exact).
layout(local_size_x = 64) in;

layout(r32f, binding = 0) uniform readonly image2D u_alpha;
layout(std430, binding = 0) readonly buffer In { uint src[]; };
layout(std430, binding = 1) writeonly buffer Out { uint dst[]; };
uniform ivec2 u_size;
uniform int u_from_alpha;
uniform float u_scale;

void main() {
  int y = int(gl_GlobalInvocationID.x);
  if (y >= u_size.y) return;
  uint sum = 0u;
  int base = y * u_size.x;
  for (int x = 0; x < u_size.x; ++x) {
    uint v = u_from_alpha != 0 ? uint(imageLoad(u_alpha, ivec2(x, y)).r * u_scale + 0.5)
                               : src[base + x];
    sum += v;
    dst[base + x] = sum;
  }
}
