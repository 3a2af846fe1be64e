#version 450
// Per-pixel rows from the camera's hits, one uvec4 storage word of one
// pixel's row per invocation.
//   MODE 0 (interpolate): the pixel's row is the barycentric combination of
//          the rows of its triangle's three points, w0·row[v0] + u·row[v1] +
//          v·row[v2] with w0 = 1 − u − v (shaded colours in the points mode,
//          latents in the pixels mode);
//   MODE 1 (mask): the pixel's own row where its ray hit the scene.
// A pixel whose ray missed gets a zero row. Rows are Rows (stride a multiple
// of 8 elements, packed in uvec4 words); arithmetic in afp, one rounding on
// store, saturation counted.
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#include "precision.glsl"

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint WORDS = 1; // uvec4 words per row
layout(constant_id = 2) const uint MODE = 0;

layout(binding = 0) readonly buffer Hits { vec4 hits[]; };
layout(binding = 1) readonly buffer Values { uvec4 x[]; };
layout(binding = 2) writeonly buffer Out { uvec4 y[]; };
layout(binding = 3) buffer Stats { uint saturated_total; };
layout(binding = 4) uniform utextureBuffer tris; // (v0, v1, v2, 0) per triangle

layout(push_constant) uniform P { uint n; } p; // pixels x WORDS items

#if SFP_PER_UVEC4 == 8
uvec4 weighted(uvec4 a, uvec4 b, uvec4 c, afp wa, afp wb, afp wc, inout uint sat) {
    const afpvec4 lo = wa * sfp_lo(a) + wb * sfp_lo(b) + wc * sfp_lo(c);
    const afpvec4 hi = wa * sfp_hi(a) + wb * sfp_hi(b) + wc * sfp_hi(c);
    return sfp_pack8(sfp_saturate(lo, sat), sfp_saturate(hi, sat));
}
#else
uvec4 weighted(uvec4 a, uvec4 b, uvec4 c, afp wa, afp wb, afp wc, inout uint sat) {
    const afpvec4 v = wa * sfp_4(a) + wb * sfp_4(b) + wc * sfp_4(c);
    return sfp_pack4(sfp_saturate(v, sat));
}
#endif

void main() {
    const uint k = gl_GlobalInvocationID.x;
    if (k >= p.n) return;
    const uint px = k / WORDS, w = k % WORDS;
    const vec4 h = hits[px];
    const uint t = floatBitsToUint(h.y);
    if (t == ~0u) {
        y[k] = uvec4(0);
        return;
    }
    uint sat = 0;
    if (MODE == 1) {
        y[k] = x[k];
    } else {
        const uvec3 v = texelFetch(tris, int(t)).xyz;
        const afp wu = afp(h.z), wv = afp(h.w);
        const afp w0 = afp(1.0 - h.z - h.w);
        y[k] = weighted(x[v.x * WORDS + w], x[v.y * WORDS + w], x[v.z * WORDS + w], w0, wu, wv, sat);
    }
    if (sat > 0) atomicAdd(saturated_total, sat);
}
