#version 450 core
// Visibility estimation (render/visibility.h): nu = 1 - mean accumulated opacity over each
// block's screen rectangle, from the summed-area table (inclusive, integer units of
// 1 / u_scale, exact modulo 2^32: a rectangle sum never exceeds 2^32 - 1).
layout(local_size_x = 64) in;

struct BlockRect {
  ivec4 rect;   // x0, y0, x1, y1 (pixels, half-open)
  ivec4 index;  // .x: the block's index in the output
};
layout(std430, binding = 0) readonly buffer Rects { BlockRect rects[]; };
layout(std430, binding = 1) readonly buffer Sat { uint sat[]; };
layout(std430, binding = 2) buffer Nu { float nu[]; };

uniform int u_begin;
uniform int u_end;
uniform int u_width;
uniform float u_scale;

uint at(int x, int y) { return (x < 0 || y < 0) ? 0u : sat[y * u_width + x]; }

void main() {
  int i = u_begin + int(gl_GlobalInvocationID.x);
  if (i >= u_end) return;
  ivec4 r = rects[i].rect;
  int out_index = rects[i].index.x;
  if (r.z <= r.x || r.w <= r.y) {
    nu[out_index] = 1.0;
    return;
  }
  uint sum = at(r.z - 1, r.w - 1) - at(r.x - 1, r.w - 1) - at(r.z - 1, r.y - 1) + at(r.x - 1, r.y - 1);
  float area = float(r.z - r.x) * float(r.w - r.y);
  nu[out_index] = 1.0 - float(sum) / (area * u_scale);
}
