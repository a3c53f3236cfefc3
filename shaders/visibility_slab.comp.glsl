#version 450 core
// Visibility estimation (render/visibility.h): composites one group of view-aligned slices
// of the low-resolution opacity volume into the accumulated opacity, front to back.
// One invocation per pixel of the estimate (a tile of the view's pixels; u_ndc_step: its
// size in NDC, so the ray goes through the tile's centre); slice k lies at view depth u_z0 + (k + 0.5) * u_dz and stands
// for a slab of thickness u_dz, i.e. a ray segment of u_dz / cos(angle to the view axis).
layout(local_size_x = 8, local_size_y = 8) in;

layout(r32f, binding = 0) uniform image2D u_alpha;
uniform sampler3D u_kappa;      // optical depth per physical unit
uniform mat4 u_inv_view_proj;   // clip -> physical
uniform vec3 u_eye;
uniform vec3 u_forward;
uniform vec3 u_extent;          // the volume spans [0, u_extent]
uniform vec3 u_tex_scale;       // physical -> texture coordinate
uniform ivec2 u_size;           // the estimate's image
uniform vec2 u_ndc_step;        // one estimate pixel in NDC
uniform float u_z0;
uniform float u_dz;
uniform int u_first;
uniform int u_count;

void main() {
  ivec2 px = ivec2(gl_GlobalInvocationID.xy);
  if (px.x >= u_size.x || px.y >= u_size.y) return;
  vec2 ndc = vec2((float(px.x) + 0.5) * u_ndc_step.x - 1.0, 1.0 - (float(px.y) + 0.5) * u_ndc_step.y);
  vec4 n = u_inv_view_proj * vec4(ndc, -1.0, 1.0);
  vec4 f = u_inv_view_proj * vec4(ndc, 1.0, 1.0);
  vec3 dir = normalize(f.xyz / f.w - n.xyz / n.w);
  float cosine = dot(dir, u_forward);
  float step_length = u_dz / cosine;
  float a = imageLoad(u_alpha, px).r;
  if (a >= 0.999) return;  // opaque already: nothing behind changes the estimate
  // Only the slices where the ray is inside the volume (one more either side; the bounds
  // test below decides at the faces, as on the CPU).
  vec3 inv_dir = 1.0 / dir;
  vec3 t0 = (vec3(0.0) - u_eye) * inv_dir, t1 = (u_extent - u_eye) * inv_dir;
  vec3 tmin = min(t0, t1), tmax = max(t0, t1);
  float s0 = max(max(tmin.x, tmin.y), tmin.z), s1 = min(min(tmax.x, tmax.y), tmax.z);
  if (s1 < s0) return;
  int k0 = max(u_first, int(floor((s0 * cosine - u_z0) / u_dz - 0.5)) - 1);
  int k1 = min(u_first + u_count, int(ceil((s1 * cosine - u_z0) / u_dz - 0.5)) + 2);
  for (int k = k0; k < k1 && a < 0.999; ++k) {
    float z = u_z0 + (float(k) + 0.5) * u_dz;
    vec3 p = u_eye + dir * (z / cosine);
    if (any(lessThan(p, vec3(0.0))) || any(greaterThan(p, u_extent))) continue;
    float kappa = texture(u_kappa, p * u_tex_scale).r;
    a += (1.0 - a) * (1.0 - exp(-kappa * step_length));
  }
  imageStore(u_alpha, px, vec4(a, 0.0, 0.0, 0.0));
}
