#version 450 core
// Proxy geometry of the ray caster: the world box of one block of the cut per instance,
// drawn with front faces culled, so that every pixel the box covers gets exactly one
// fragment (also with the eye inside the box). The cube is generated from gl_VertexID.
#include "block_common.glsl"

uniform mat4 view_proj;
uniform int block_base;  // index of this draw's first block (gl_BaseInstance needs GL 4.6)

flat out int block_index;

// 12 triangles, counter-clockwise seen from outside; corner c = x | y << 1 | z << 2.
const int kCorners[36] = int[36](0, 4, 2, 2, 4, 6,   // -x
                                 1, 3, 5, 3, 7, 5,   // +x
                                 0, 1, 4, 1, 5, 4,   // -y
                                 2, 6, 3, 3, 6, 7,   // +y
                                 0, 2, 1, 1, 2, 3,   // -z
                                 4, 5, 6, 5, 7, 6);  // +z

void main() {
  block_index = block_base + gl_InstanceID;
  Block b = blocks[block_index];
  int c = kCorners[gl_VertexID];
  vec3 p = mix(b.box_lo.xyz, b.box_hi.xyz, vec3(c & 1, (c >> 1) & 1, (c >> 2) & 1));
  gl_Position = view_proj * vec4(p, 1.0);
}
