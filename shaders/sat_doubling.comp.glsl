#version 450 core
// Summed-area table, the paper's method (PAPER.md Sec. 6): pass i adds the value 2^(i-1)
// to the left (rows) or above (columns), T_i(p) = T_{i-1}(p) + T_{i-1}(p - offset),
// ping-ponging between two buffers; log2(w) passes along x then log2(h) along y.
layout(local_size_x = 8, local_size_y = 8) in;

layout(std430, binding = 0) readonly buffer In { uint src[]; };
layout(std430, binding = 1) writeonly buffer Out { uint dst[]; };
uniform ivec2 u_size;
uniform ivec2 u_offset;

void main() {
  ivec2 p = ivec2(gl_GlobalInvocationID.xy);
  if (p.x >= u_size.x || p.y >= u_size.y) return;
  int i = p.y * u_size.x + p.x;
  ivec2 q = p - u_offset;
  uint v = src[i];
  if (q.x >= 0 && q.y >= 0) v += src[q.y * u_size.x + q.x];
  dst[i] = v;
}
