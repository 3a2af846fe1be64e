#version 450
// Spherical-harmonics double product per pixel (the SH baseline's shading):
// rgb[c] = sum_k T[c][k] L[c][k], the light L the same for every pixel.
//
// One invocation per pixel. The transport row is read by texel fetch (8
// halves or 4 floats per fetch, a plain gather on lavapipe); the light is read
// at lane-uniform addresses, which costs one scalar load per 4 values.
//
// Layouts:
//   t  [N][3][C8] transport coefficients, each channel zero padded to C8 (a
//      multiple of 8) so that no texel straddles two channels
//   y  [N][8] rgb (Rows of 3 columns)
//   l  [3][C8] light coefficients, fp32, zero padded like t
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#extension GL_EXT_control_flow_attributes : require
#include "precision.glsl"

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint C8 = 64; // coefficients per channel, padded to 8

layout(binding = 0) uniform utextureBuffer t;
layout(binding = 1) writeonly buffer Y { uvec4 y[]; };
layout(binding = 2) buffer Stats { uint saturated; } stats;
layout(binding = 3) readonly buffer L { vec4 l[]; };

layout(push_constant) uniform P { uint n; } p;

uint saturated = 0;
#include "rgb_out.glsl"

void main() {
    const uint i = gl_GlobalInvocationID.x;
    if (i >= p.n) return;
    const uint words = C8 / SFP_PER_UVEC4; // texels per channel
    afp rgb[3];
    [[unroll]] for (uint c = 0; c < 3; c++) {
        afpvec4 s = afpvec4(0);
        const uint t0 = (3 * i + c) * words;
        for (uint w = 0; w < words; w++) {
            const uvec4 word = texelFetch(t, int(t0 + w));
            const uint l0 = (c * C8 + w * SFP_PER_UVEC4) / 4;
#if SFP_PER_UVEC4 == 8
            s += sfp_lo(word) * afpvec4(l[l0]) + sfp_hi(word) * afpvec4(l[l0 + 1]);
#else
            s += sfp_4(word) * afpvec4(l[l0]);
#endif
        }
        rgb[c] = (s.x + s.y) + (s.z + s.w);
    }
    store_rgb(i, afpvec4(rgb[0], rgb[1], rgb[2], afp(0)));
    if (saturated != 0) atomicAdd(stats.saturated, saturated);
}
