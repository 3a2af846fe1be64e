#version 450
// Spherical-Gaussian triple product per pixel (the SG baseline's relighting
// shading): rgb[c] = 2 pi sum_v sum_b sum_l a_v a_b a_l K(v, b, l), with
// K the closed-form integral of the three lobes' product. The product of a
// visibility lobe and a BRDF lobe is itself a lobe (lv mu_v + lb mu_b,
// lv + lb, amplitude a_v a_b), so each (V, B) pair is sg_dpi.comp's sum over
// the light's lobes: J^2 JL terms per channel (J = 16: 4,096).
//
// One invocation per pixel; the pixel's BRDF lobes of a channel are decoded
// once into registers, the visibility lobes one by one; padding lobes
// (amplitude 0) are skipped. The light's lobes, the same for every pixel,
// come pre-multiplied and are read at lane-uniform addresses.
//
// Layouts:
//   v, b [N][3][J2][4] (oct.x, oct.y, lambda, a) as sg_dpi.comp's t, both
//        padded to the same J2 (even), padding lobes all zero
//   y    [N][8] rgb (Rows of 3 columns)
//   l    [3][JL][2] vec4: (ll mu_l, ll), (a_l, 0, 0, 0), fp32
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#extension GL_EXT_control_flow_attributes : require
#include "precision.glsl"

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint J2 = 16; // visibility and BRDF lobes per channel, even
layout(constant_id = 2) const uint JL = 16; // light lobes per channel

layout(binding = 0) uniform utextureBuffer v;
layout(binding = 1) uniform utextureBuffer b;
layout(binding = 2) writeonly buffer Y { uvec4 y[]; };
layout(binding = 3) buffer Stats { uint saturated; } stats;
layout(binding = 4) readonly buffer L { vec4 l[]; };

layout(push_constant) uniform P { uint n; } p;

uint saturated = 0;
#include "rgb_out.glsl"
#include "sg_lobe.glsl"

// light_sum unrolled over at most 64 light lobes (JL <= 64, checked by the
// launcher). llvmpipe (lavapipe) ends every loop of an invocation silently
// once the invocation has run 65,535 loop iterations in all (Mesa gallivm's
// LP_MAX_TGSI_LOOP_ITERATIONS): with the light's lobes in a loop, J² JL
// iterations per channel passed it at 64 lobes (wrong, partly zero frames);
// unrolled, 3 (J² + 2J) remain.
// (Written out by macros, not as an [[unroll]] loop: the hint alone left
// llvmpipe counting its iterations.)
#define LIGHT_TERM(k)                                                              \
    if ((k) < JL) {                                                                \
        const vec4 wl = l[2 * (c * JL + (k))];                                     \
        const float al = l[2 * (c * JL + (k)) + 1].x;                              \
        const float u = length(w + wl.xyz);                                        \
        const float sum = s + wl.w;                                                \
        const float kk = u < 1e-3 ? exp(-sum) * (2.0 + u * u / 3.0)                \
                                  : (exp(u - sum) - exp(-u - sum)) / u;            \
        acc += al * kk;                                                            \
    }
#define LIGHT_TERMS8(k) LIGHT_TERM(k) LIGHT_TERM(k + 1u) LIGHT_TERM(k + 2u) LIGHT_TERM(k + 3u) \
    LIGHT_TERM(k + 4u) LIGHT_TERM(k + 5u) LIGHT_TERM(k + 6u) LIGHT_TERM(k + 7u)
float light_sum_unrolled(uint c, vec3 w, float s) {
    float acc = 0.0;
    LIGHT_TERMS8(0u) LIGHT_TERMS8(8u) LIGHT_TERMS8(16u) LIGHT_TERMS8(24u)
    LIGHT_TERMS8(32u) LIGHT_TERMS8(40u) LIGHT_TERMS8(48u) LIGHT_TERMS8(56u)
    return acc;
}

// Lobe e of a record: two lobes per fp16 texel, one per fp32 texel.
#if SFP_PER_UVEC4 == 8
#define LOBE(t, e) vec4(((e) & 1u) == 0u ? sfp_lo(texelFetch(t, int((e) / 2))) : sfp_hi(texelFetch(t, int((e) / 2))))
#else
#define LOBE(t, e) vec4(sfp_4(texelFetch(t, int(e))))
#endif

void main() {
    const uint i = gl_GlobalInvocationID.x;
    if (i >= p.n) return;
    afp rgb[3];
    [[unroll]] for (uint c = 0; c < 3; c++) {
        const uint t0 = (3 * i + c) * J2; // first lobe of the channel
        vec3 wb[J2];
        float sb[J2], ab[J2];
        for (uint k = 0; k < J2; k++) {
            const vec4 lb = LOBE(b, t0 + k);
            wb[k] = lb.z * oct_decode(lb.xy);
            sb[k] = lb.z;
            ab[k] = lb.w;
        }
        // fp32 in every variant, as the light sum (see sg_lobe.glsl).
        float s = 0.0;
        for (uint j = 0; j < J2; j++) {
            const vec4 lv = LOBE(v, t0 + j);
            if (lv.w == 0.0) continue;
            const vec3 wv = lv.z * oct_decode(lv.xy);
            for (uint k = 0; k < J2; k++) {
                if (ab[k] == 0.0) continue;
                s += lv.w * ab[k] * light_sum_unrolled(c, wv + wb[k], lv.z + sb[k]);
            }
        }
        rgb[c] = afp(6.283185307179586 * s);
    }
    store_rgb(i, afpvec4(rgb[0], rgb[1], rgb[2], afp(0)));
    if (saturated != 0) atomicAdd(stats.saturated, saturated);
}
