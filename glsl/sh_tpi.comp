#version 450
// Spherical-harmonics triple product per pixel (the SH baseline's glossy
// relighting): rgb[c] = sum_ijk G_ijk L[c][i] V[c][j] B[c][k], with the real
// Gaunt coefficients G.
//
// Skip what a frame doesn't need: the light is the same for every pixel, so
// the launcher folds it into the light's product matrix M[c][j][k] =
// sum_i G_ijk L[c][i] once per frame (on the host, from the sparse Gaunt
// table), and per pixel only the bilinear form V^T M B remains: C^2 MACs per
// channel instead of one per non-zero Gaunt coefficient and pixel.
//
// One invocation per pixel: B's channel is held in a private array (8 values
// per word, as the fused MLP keeps activations), V is streamed by texel fetch,
// and M is read at lane-uniform addresses.
//
// Layouts:
//   v, b  [N][3][C8] visibility and BRDF coefficients, channels zero padded to C8
//   y     [N][8] rgb (Rows of 3 columns)
//   m     [3][C8][C8] fp32, zero in the padding
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#extension GL_EXT_control_flow_attributes : require
#include "precision.glsl"

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint C8 = 64; // coefficients per channel, padded to 8

layout(binding = 0) uniform utextureBuffer v;
layout(binding = 1) uniform utextureBuffer b;
layout(binding = 2) writeonly buffer Y { uvec4 y[]; };
layout(binding = 3) buffer Stats { uint saturated; } stats;
layout(binding = 4) readonly buffer M { vec4 m[]; };

layout(push_constant) uniform P { uint n; } p;

uint saturated = 0;
#include "rgb_out.glsl"

uvec4 bw[C8 / SFP_PER_UVEC4];

// sum_k M[row][k] B[k] over one channel's B in bw.
afp row_dot(uint row) {
    afpvec4 s = afpvec4(0);
    const uint m0 = row * (C8 / 4);
    for (uint w = 0; w < C8 / SFP_PER_UVEC4; w++) {
#if SFP_PER_UVEC4 == 8
        s += sfp_lo(bw[w]) * afpvec4(m[m0 + 2 * w]) + sfp_hi(bw[w]) * afpvec4(m[m0 + 2 * w + 1]);
#else
        s += sfp_4(bw[w]) * afpvec4(m[m0 + w]);
#endif
    }
    return (s.x + s.y) + (s.z + s.w);
}

void main() {
    const uint i = gl_GlobalInvocationID.x;
    if (i >= p.n) return;
    const uint words = C8 / SFP_PER_UVEC4;
    afp rgb[3];
    [[unroll]] for (uint c = 0; c < 3; c++) {
        const uint t0 = (3 * i + c) * words;
        for (uint w = 0; w < words; w++) bw[w] = texelFetch(b, int(t0 + w));
        afp s = afp(0);
        for (uint w = 0; w < words; w++) {
            const uvec4 word = texelFetch(v, int(t0 + w));
            const uint j0 = c * C8 + w * SFP_PER_UVEC4;
#if SFP_PER_UVEC4 == 8
            const afpvec4 lo = sfp_lo(word), hi = sfp_hi(word);
            const afp vj[8] = afp[8](lo.x, lo.y, lo.z, lo.w, hi.x, hi.y, hi.z, hi.w);
#else
            const afpvec4 lo = sfp_4(word);
            const afp vj[4] = afp[4](lo.x, lo.y, lo.z, lo.w);
#endif
            [[unroll]] for (uint j = 0; j < SFP_PER_UVEC4; j++) s += vj[j] * row_dot(j0 + j);
        }
        rgb[c] = s;
    }
    store_rgb(i, afpvec4(rgb[0], rgb[1], rgb[2], afp(0)));
    if (saturated != 0) atomicAdd(stats.saturated, saturated);
}
