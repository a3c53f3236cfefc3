// Shared by the ray caster's stages (included, no #version): the per-block record of a cut
// and the ray/box intersection. Layout must match render/renderer.cc's GpuBlock (std430).
struct Block {
  vec4 box_lo;      // world box of the node, physical units; w: sampling step (physical)
  vec4 box_hi;      // w: level of the node
  vec4 tex_scale;   // atlas texels per physical unit (1 / (spacing * level scale))
  vec4 tex_offset;  // atlas texel = position * tex_scale + tex_offset  (t = w/s - lo + 1)
  vec4 clamp_lo;    // the slot's first and last texel centres: samples never bleed into
  vec4 clamp_hi;    // a neighbouring slot
};

layout(std430, binding = 0) readonly buffer Blocks { Block blocks[]; };

// Entry and exit distances of the ray eye + t * dir through the box [lo, hi].
vec2 ray_box(vec3 eye, vec3 dir, vec3 lo, vec3 hi) {
  vec3 inv = 1.0 / mix(dir, vec3(1e-20), lessThan(abs(dir), vec3(1e-20)));
  vec3 ta = (lo - eye) * inv;
  vec3 tb = (hi - eye) * inv;
  vec3 tmin = min(ta, tb);
  vec3 tmax = max(ta, tb);
  return vec2(max(max(tmin.x, tmin.y), tmin.z), min(min(tmax.x, tmax.y), tmax.z));
}
