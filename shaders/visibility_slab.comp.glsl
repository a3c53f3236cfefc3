#version 450 core
// Visibility estimation (render/visibility.h): composites one group of view-aligned slices
// of the low-resolution opacity volume into the accumulated opacity, front to back.
// One invocation per pixel; slice k lies at view depth u_z0 + (k + 0.5) * u_dz and stands
// for a slab of thickness u_dz, i.e. a ray segment of u_dz / cos(angle to the view axis).
layout(local_size_x = 8, local_size_y = 8) in;

layout(r32f, binding = 0) uniform image2D u_alpha;
uniform sampler3D u_kappa;      // optical depth per physical unit
uniform mat4 u_inv_view_proj;   // clip -> physical
uniform vec3 u_eye;
uniform vec3 u_forward;
uniform vec3 u_extent;          // the volume spans [0, u_extent]
uniform vec3 u_tex_scale;       // physical -> texture coordinate
uniform ivec2 u_size;
uniform float u_z0;
uniform float u_dz;
uniform int u_first;
uniform int u_count;

void main() {
  ivec2 px = ivec2(gl_GlobalInvocationID.xy);
  if (px.x >= u_size.x || px.y >= u_size.y) return;
  vec2 ndc = vec2((float(px.x) + 0.5) / float(u_size.x) * 2.0 - 1.0,
                  1.0 - (float(px.y) + 0.5) / float(u_size.y) * 2.0);
  vec4 n = u_inv_view_proj * vec4(ndc, -1.0, 1.0);
  vec4 f = u_inv_view_proj * vec4(ndc, 1.0, 1.0);
  vec3 dir = normalize(f.xyz / f.w - n.xyz / n.w);
  float cosine = dot(dir, u_forward);
  float step_length = u_dz / cosine;
  float a = imageLoad(u_alpha, px).r;
  for (int k = u_first; k < u_first + u_count; ++k) {
    float z = u_z0 + (float(k) + 0.5) * u_dz;
    vec3 p = u_eye + dir * (z / cosine);
    if (any(lessThan(p, vec3(0.0))) || any(greaterThan(p, u_extent))) continue;
    float kappa = texture(u_kappa, p * u_tex_scale).r;
    a += (1.0 - a) * (1.0 - exp(-kappa * step_length));
  }
  imageStore(u_alpha, px, vec4(a, 0.0, 0.0, 0.0));
}
