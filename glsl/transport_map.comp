#version 450
// Per-pixel spherical functions as octahedral maps, straight into the
// encoder's input layout: one invocation per (texel, pixel of the batch).
//
// MODE (specialization constant):
//   0 transport for DPI   T(w) = V(w) max(0, n.w) albedo / pi     (RGB)
//   1 visibility          V(w) in all three channels
//   2 BRDF slice for TPI  f_r(w, w_o) max(0, n.w), Burley's principled subset
//                         (no rays: the view direction w_o is fixed per pixel)
// Skip what a pixel doesn't need: texels below the shading horizon (n.w <= 0)
// are 0 without a ray, texels below the geometric surface (ng.w <= 0) are
// occluded by it, and a pixel flagged by the host as seeing no geometry in
// its hemisphere (one BVH query of its tangent half-space) traces nothing.
// Visibility rays start at p + eps ng and use the any-hit traversal.
//
// Layouts:
//   px    [B][6] vec4: (p, eps), (n, flags), (ng, 0), (base rgb, roughness),
//         (w_o, metallic), (specular, 0, 0, 0); flags bit 0 = nothing above
//   maps  [B * N * N][8] storage type: row (b, iy, ix), channels r, g, b, 0...
//   stats values saturated on store (sharp specular peaks beyond fp16)
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#include "precision.glsl"
#include "octahedral.glsl"
#include "brdf.glsl"
#include "bvh.glsl"

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint STACK = 64;
layout(constant_id = 2) const uint MODE = 0;

layout(binding = 0) readonly buffer Px { vec4 px[]; };
layout(binding = 1) writeonly buffer Maps { uvec4 y[]; };
layout(binding = 2) buffer Stats { uint saturated; } stats;
layout(binding = 3) uniform utextureBuffer nodes;
layout(binding = 4) uniform utextureBuffer tris;

layout(push_constant) uniform P {
    uint n;      // map resolution N
    uint pixels; // pixels in this batch
} p;

uint stack[STACK];
#include "bvh_traverse.glsl"

uint saturated = 0;
#include "rgb_out.glsl"

void main() {
    const uint t = gl_GlobalInvocationID.x, b = gl_GlobalInvocationID.y;
    const uint nn = p.n * p.n;
    if (t >= nn || b >= p.pixels) return;
    const vec3 w = texel_direction(t % p.n, t / p.n, p.n);
    const vec4 pe = px[6 * b], nf = px[6 * b + 1], ng = px[6 * b + 2];
    const float cosn = dot(nf.xyz, w);
    vec3 value = vec3(0.0);
    if (cosn > 0.0) {
        if (MODE == 2) {
            const vec4 base = px[6 * b + 3], wo = px[6 * b + 4];
            value = principled_brdf(nf.xyz, w, wo.xyz, base.rgb, base.w, wo.w, px[6 * b + 5].x) * cosn;
        } else {
            float vis = 0.0;
            if (dot(ng.xyz, w) > 0.0) {
                vis = 1.0;
                if ((floatBitsToUint(nf.w) & 1u) == 0u) {
                    const PreparedRay r = prepare_ray(pe.xyz + pe.w * ng.xyz, w);
                    float tmax = 3.0e38;
                    vec2 uv;
                    if (bvh_trace(r, 0.0, tmax, uv, true) != ~0u) vis = 0.0;
                }
            }
            value = MODE == 0 ? vis * cosn * px[6 * b + 3].rgb / NBF_PI : vec3(vis);
        }
    }
    store_rgb(b * nn + t, afpvec4(afp(value.r), afp(value.g), afp(value.b), afp(0)));
    if (saturated != 0) atomicAdd(stats.saturated, saturated);
}
