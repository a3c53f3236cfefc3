#version 450 core
// Front-to-back ray casting of one block of the cut (PAPER.md section 7).
//
// Sampling: along each pixel's ray, the samples of a level-l block sit on one grid
// t_k = k * step_l (distance from the eye), step_l = level scale * leaf step, shared by
// every block of that level. Sample k stands for the ray segment [t_k - step/2, t_k + step/2)
// clipped to the block, and its opacity is corrected for that segment's length:
//   alpha = 1 - (1 - alpha_tf)^(length / ref_length) = 1 - 2^(-depth * length / ref_length)
// with depth = -log2(1 - alpha_tf) stored in the transfer function's texture
// so a segment split between two blocks composites to exactly the unsplit one (seamless
// within a level; a cut drawn block by block equals the volume drawn as one texture), and a
// homogeneous region has the same opacity at every level (coarse blocks step further).
// Samples near a face may lie up to half a step outside the block; its apron holds the
// level's own neighbouring voxels there, so nothing cracks between levels.
#include "block_common.glsl"

uniform mat4 inv_view_proj;
uniform vec3 eye;
uniform vec2 viewport;
uniform sampler3D atlas;
uniform vec3 atlas_inv_size;
uniform sampler1D tf;
uniform float tf_size;
uniform vec2 value_map;     // transfer-function coordinate = texel * x + y
uniform float ref_length;   // the distance the transfer function's opacity is given for
uniform bool shading;
uniform float ert_threshold;
uniform bool read_accum;    // early ray termination across blocks: read the accumulation
uniform sampler2D accum;    // what the blocks in front left (after a texture barrier)
uniform int max_steps;

flat in int block_index;
layout(location = 0) out vec4 frag;

float fetch(vec3 texel, Block b) {
  return texture(atlas, clamp(texel, b.clamp_lo.xyz, b.clamp_hi.xyz) * atlas_inv_size).r;
}

vec3 shade(vec3 rgb, vec3 texel, Block b, vec3 dir) {
  const float h = 0.5;  // texels: stays inside the apron for any sample of the tile
  vec3 g = vec3(fetch(texel + vec3(h, 0, 0), b) - fetch(texel - vec3(h, 0, 0), b),
                fetch(texel + vec3(0, h, 0), b) - fetch(texel - vec3(0, h, 0), b),
                fetch(texel + vec3(0, 0, h), b) - fetch(texel - vec3(0, 0, h), b));
  g *= b.tex_scale.xyz;  // per texel -> per physical unit (anisotropic spacing)
  float len = length(g);
  if (len < 1e-8) return rgb;
  vec3 n = -g / len;     // outward from dense material
  vec3 l = -dir;         // headlight
  float diffuse = abs(dot(n, l));
  float specular = pow(diffuse, 24.0);
  return rgb * (0.25 + 0.75 * diffuse) + vec3(0.25 * specular);
}

void main() {
  Block b = blocks[block_index];
  float dst_alpha = 0.0;
  if (read_accum) {
    dst_alpha = texelFetch(accum, ivec2(gl_FragCoord.xy), 0).a;
    if (dst_alpha >= ert_threshold) discard;
  }
  vec2 ndc = gl_FragCoord.xy / viewport * 2.0 - 1.0;
  vec4 far_point = inv_view_proj * vec4(ndc, 1.0, 1.0);
  vec3 dir = normalize(far_point.xyz / far_point.w - eye);
  vec2 span = ray_box(eye, dir, b.box_lo.xyz, b.box_hi.xyz);
  float t0 = max(span.x, 0.0), t1 = span.y;
  if (t1 <= t0) discard;

  float step = b.box_lo.w;
  float half_step = 0.5 * step;
  float remaining = 1.0 - dst_alpha;  // transmittance in front of this block
  vec4 acc = vec4(0.0);
  float k = floor(t0 / step + 0.5);
  // Sample positions advance by a constant texel step; t is tracked for the clipping.
  vec3 texel = (eye + dir * (k * step)) * b.tex_scale.xyz + b.tex_offset.xyz;
  vec3 texel_step = dir * step * b.tex_scale.xyz;
  float inv_ref = 1.0 / ref_length;
  for (int i = 0; i < max_steps; ++i, k += 1.0, texel += texel_step) {
    float tk = k * step;
    float a = max(tk - half_step, t0);
    if (a >= t1) break;
    float len = min(tk + half_step, t1) - a;
    if (len <= 0.0) continue;
    float v = fetch(texel, b);
    float u = clamp(v * value_map.x + value_map.y, 0.0, 1.0);
    vec4 c = texture(tf, (u * (tf_size - 1.0) + 0.5) / tf_size);
    // c.a is the optical depth per reference length, -log2(1 - opacity) (see renderer.cc),
    // so the opacity of a segment is 1 - 2^(-depth * length / ref_length).
    if (c.a <= 0.0) continue;
    float alpha = 1.0 - exp2(-c.a * len * inv_ref);
    vec3 rgb = shading ? shade(c.rgb, texel, b, dir) : c.rgb;
    acc.rgb += (1.0 - acc.a) * alpha * rgb;
    acc.a += (1.0 - acc.a) * alpha;
    if (1.0 - remaining * (1.0 - acc.a) >= ert_threshold) break;
  }
  if (acc.a <= 0.0) discard;
  frag = acc;  // premultiplied; blended front to back: dst += (1 - dst.a) * src
}
