#version 450 core
// Summed-area table, row-scan method, second pass: each invocation turns one column of
// row prefix sums into the table, in place (prefix sums along y, modulo 2^32).
layout(local_size_x = 64) in;

layout(std430, binding = 1) buffer Table { uint table[]; };
uniform ivec2 u_size;

void main() {
  int x = int(gl_GlobalInvocationID.x);
  if (x >= u_size.x) return;
  uint sum = 0u;
  for (int y = 0; y < u_size.y; ++y) {
    int i = y * u_size.x + x;
    sum += table[i];
    table[i] = sum;
  }
}
