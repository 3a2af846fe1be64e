#version 450
// Spherical-Gaussian double product per pixel (the SG baseline's shading):
// rgb[c] = sum_t sum_l a_t a_l K(t, l), the closed-form product integral of
// two lobes G(w) = a exp(lambda (mu.w - 1)):
//   K = 2 pi (exp(|u| - s) - exp(-|u| - s)) / |u|,  u = lt mu_t + ll mu_l, s = lt + ll
// (the stable form: no exp(+lambda) overflow for sharp lobes).
//
// One invocation per pixel. A transport lobe is 4 stored numbers (the paper's
// storage count: axis 2, sharpness 1, amplitude 1): the axis as signed
// octahedral coordinates in [-1, 1]^2, decoded here. The light's lobes, the
// same for every pixel, come pre-multiplied (ll mu_l, ll) and are read at
// lane-uniform addresses.
//
// Layouts:
//   t  [N][3][J2][4] (oct.x, oct.y, lambda, a), J2 = lobes rounded up to even
//      (whole texels), padding lobes all zero (a = 0 adds nothing)
//   y  [N][8] rgb (Rows of 3 columns)
//   l  [3][JL][2] vec4: (ll mu_l, ll), (a_l, 0, 0, 0), fp32
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#extension GL_EXT_control_flow_attributes : require
#include "precision.glsl"

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint J2 = 16; // transport lobes per channel, even
layout(constant_id = 2) const uint JL = 16; // light lobes per channel

layout(binding = 0) uniform utextureBuffer t;
layout(binding = 1) writeonly buffer Y { uvec4 y[]; };
layout(binding = 2) buffer Stats { uint saturated; } stats;
layout(binding = 3) readonly buffer L { vec4 l[]; };

layout(push_constant) uniform P { uint n; } p;

uint saturated = 0;
#include "rgb_out.glsl"

#include "sg_lobe.glsl"

// a_t * sum_l a_l K(t, l) for one transport lobe (the 2 pi applied by the
// caller). In fp32 in every variant: u - s cancels (both near the sharpness,
// up to thousands), which fp16 cannot resolve; only the sum over lobes is afp.
afp lobe_dpi(uint c, vec4 lobe) {
    return afp(lobe.w * light_sum(c, lobe.z * oct_decode(lobe.xy), lobe.z));
}

void main() {
    const uint i = gl_GlobalInvocationID.x;
    if (i >= p.n) return;
    afp rgb[3];
    [[unroll]] for (uint c = 0; c < 3; c++) {
        afp s = afp(0);
        const uint t0 = (3 * i + c) * J2; // first lobe of the channel
        for (uint j = 0; j < J2; j += 2) {
#if SFP_PER_UVEC4 == 8
            const uvec4 word = texelFetch(t, int((t0 + j) / 2));
            s += lobe_dpi(c, vec4(sfp_lo(word))) + lobe_dpi(c, vec4(sfp_hi(word)));
#else
            s += lobe_dpi(c, vec4(sfp_4(texelFetch(t, int(t0 + j)))));
            s += lobe_dpi(c, vec4(sfp_4(texelFetch(t, int(t0 + j + 1)))));
#endif
        }
        rgb[c] = afp(6.283185307179586) * s;
    }
    store_rgb(i, afpvec4(rgb[0], rgb[1], rgb[2], afp(0)));
    if (saturated != 0) atomicAdd(stats.saturated, saturated);
}
