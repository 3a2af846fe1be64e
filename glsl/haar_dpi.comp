#version 450
// Haar-wavelet double product per pixel (the wavelet baseline's shading,
// Ng et al. 2003): rgb[c] = sum_k T[c][k].value * L[c][T[c][k].index], a
// sparse dot product of the pixel's kept transport coefficients with the
// light's coefficients (dense: N^2 entries per channel, the truncated ones 0).
// The scaling coefficient is the pair with index 0.
//
// One invocation per pixel; values and indices by texel fetch, the light by a
// texel gather at the stored index (one RGB texel per coefficient).
//
// Layouts:
//   t    [N][3][P8] values (storage type), channels zero padded to P8 (a multiple of 8)
//   idx  [N][3][P8] u16 coefficient indices (8 per texel), padding 0
//   y    [N][8] rgb (Rows of 3 columns)
//   l    [N_light^2] texels (r, g, b, 0) fp32 bits: the light's coefficients
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#extension GL_EXT_control_flow_attributes : require
#include "precision.glsl"

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint P8 = 32; // (index, value) pairs per channel, padded to 8

layout(binding = 0) uniform utextureBuffer t;
layout(binding = 1) uniform utextureBuffer idx;
layout(binding = 2) writeonly buffer Y { uvec4 y[]; };
layout(binding = 3) buffer Stats { uint saturated; } stats;
layout(binding = 4) uniform utextureBuffer l;

layout(push_constant) uniform P { uint n; } p;

uint saturated = 0;
#include "rgb_out.glsl"

afp light(uint index, uint c) {
    return afp(uintBitsToFloat(texelFetch(l, int(index))[c]));
}

void main() {
    const uint i = gl_GlobalInvocationID.x;
    if (i >= p.n) return;
    afp rgb[3];
    [[unroll]] for (uint c = 0; c < 3; c++) {
        afp s = afp(0);
        const uint e0 = (3 * i + c) * P8; // first element of the channel
        for (uint g = 0; g < P8 / 8; g++) {
            const uvec4 iw = texelFetch(idx, int((e0 + 8 * g) / 8));
            const uint ix[8] = uint[8](iw.x & 0xffffu, iw.x >> 16, iw.y & 0xffffu, iw.y >> 16,
                                       iw.z & 0xffffu, iw.z >> 16, iw.w & 0xffffu, iw.w >> 16);
#if SFP_PER_UVEC4 == 8
            const uvec4 vw = texelFetch(t, int((e0 + 8 * g) / 8));
            const afpvec4 lo = sfp_lo(vw), hi = sfp_hi(vw);
#else
            const afpvec4 lo = sfp_4(texelFetch(t, int((e0 + 8 * g) / 4)));
            const afpvec4 hi = sfp_4(texelFetch(t, int((e0 + 8 * g) / 4 + 1)));
#endif
            const afp val[8] = afp[8](lo.x, lo.y, lo.z, lo.w, hi.x, hi.y, hi.z, hi.w);
            [[unroll]] for (uint j = 0; j < 8; j++) s += val[j] * light(ix[j], c);
        }
        rgb[c] = s;
    }
    store_rgb(i, afpvec4(rgb[0], rgb[1], rgb[2], afp(0)));
    if (saturated != 0) atomicAdd(stats.saturated, saturated);
}
