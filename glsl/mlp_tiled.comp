#version 450
// Workgroup-tiled MLP, the GPU shape of the fused MLP (glsl/mlp_fused.comp is
// the CPU shape). A workgroup takes a tile of TR rows through every layer;
// the tile's activations stay in shared memory between layers, in the
// storage format (fp16 for the fp16 variants), in two buffers that swap roles
// layer by layer, and only the last layer's outputs go to memory.
//
// Two ways to do a layer's products, by macro:
//
// * default (the "workgroup" variant): each layer's weights pass through
//   shared memory in slices of KS inputs x all outputs, so that one load from
//   memory serves every row of the tile; each invocation keeps an RT x 16
//   block of outputs in registers (adjacent invocations: adjacent output
//   blocks of the same rows, so activation reads are broadcasts and weight
//   reads hit consecutive words).
// * NBF_COOPMAT (the "coopmat" variant, VK_NV_cooperative_matrix): each
//   subgroup computes 16 x 16 output tiles with 16 x 16 x 16 fp16 matrix
//   products accumulated in fp32; A comes from the shared activations, B
//   straight from the weights in memory (a 16 x 16 fp16 tile is 512 bytes
//   that every tile row reuses from the cache), the accumulator goes through
//   a per-subgroup shared scratch for bias and activation.
//   NBF_CMEMU builds the same kernel with the three matrix operations done
//   by plain arithmetic (32-invocation groups stand in for subgroups, each
//   invocation owning 8 elements of the 16 x 16 tile), so that the tiling,
//   the layouts and the epilogue are checked on devices without the
//   extension (lavapipe).
//
// Layer 0's bias comes from `c` (fp32): b0, or the per-frame light term of
// the first-layer split, exactly as in mlp_fused.comp.
//
// Layouts (storage-type elements unless noted):
//   x    [N][xs] rows by texel fetch (R32G32B32A32_UINT), xs a multiple of 8
//   idx  [n] u32 row indices when INDEXED
//   c    [W1] fp32 layer-0 bias
//   y    [N][ys] ys a multiple of 8
//   stats  one u32: values saturated on store
//   w    default: mlp_fused's blocked layout, layer l = MP_l/16 blocks of
//        W_l^T [K8_l][16], as uvec4 words. Matrix variants: layer l = W_l^T
//        [K16_l][MP_l] row-major fp16 (K padded to 16 with zero rows).
//   b    biases of layers 1..NL-1, each padded to MP_l
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#extension GL_EXT_control_flow_attributes : require
#if defined(NBF_COOPMAT) || defined(NBF_CMEMU)
#define NBF_MATRIX 1
#extension GL_EXT_shader_explicit_arithmetic_types_float16 : require
#extension GL_EXT_shader_16bit_storage : require
#endif
#if defined(NBF_COOPMAT)
#extension GL_NV_cooperative_matrix : require
#extension GL_KHR_memory_scope_semantics : require
#extension GL_KHR_shader_subgroup_basic : require
#endif
#include "precision.glsl"
#include "activation.glsl"

#define MT 16 // outputs per block
#define WPK (MT / SFP_PER_UVEC4)

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint NL = 1; // layers, 1..5
layout(constant_id = 2) const uint W0 = 8; // input width
layout(constant_id = 3) const uint W1 = 8;
layout(constant_id = 4) const uint W2 = 8;
layout(constant_id = 5) const uint W3 = 8;
layout(constant_id = 6) const uint W4 = 8;
layout(constant_id = 7) const uint W5 = 8;
layout(constant_id = 8) const uint ACT_H = ACT_LEAKY;
layout(constant_id = 9) const uint ACT_O = ACT_NONE;
layout(constant_id = 11) const uint INDEXED = 0;
layout(constant_id = 12) const uint TR = 16;   // rows per workgroup (a multiple of 16 for the matrix variants)
layout(constant_id = 13) const uint AMAX = 16; // widest activation row kept in shared memory, a multiple of 16
layout(constant_id = 14) const uint RT = 1;    // rows per invocation (default variant)
layout(constant_id = 15) const uint KS = 16;   // weight-slice depth, a multiple of 8 (default variant)
layout(constant_id = 16) const uint MPMAX = 16; // widest layer output, padded to 16 (default variant)

layout(binding = 0) uniform utextureBuffer x;
layout(binding = 1) readonly buffer Idx { uint idx[]; };
layout(binding = 2) readonly buffer C { vec4 c[]; };
layout(binding = 3) writeonly buffer Y { uvec4 y[]; };
layout(binding = 4) buffer Stats { uint saturated; } stats;
#if defined(NBF_MATRIX)
layout(binding = 5) readonly buffer W { float16_t w[]; };
#else
layout(binding = 5) readonly buffer W { uvec4 w[]; };
#endif
layout(binding = 6) readonly buffer B { uvec4 b[]; };

layout(push_constant) uniform P {
    uint n;
    uint xs;
    uint ys;
    float slope;
} p;

uint width(uint l) {
    return l == 0 ? W0 : l == 1 ? W1 : l == 2 ? W2 : l == 3 ? W3 : l == 4 ? W4 : W5;
}
uint k8(uint l) { return (width(l) + 7) / 8 * 8; }
uint k16(uint l) { return (width(l) + 15) / 16 * 16; }
uint mp(uint l) { return (width(l + 1) + MT - 1) / MT * MT; }
uint boff(uint l) {
    uint o = 0;
    for (uint j = 1; j < l; j++) o += mp(j);
    return o;
}

uint saturated = 0;

// Work item of tile row r, and the row of x/y it stands for (~0u: none).
uint item(uint r) { return gl_WorkGroupID.x * TR + r; }
uint row_of(uint i) {
    const uint ic = min(i, p.n - 1);
    return INDEXED != 0 ? idx[ic] : ic;
}

afpvec4 bias4(uint l, uint m) {
    if (l == 0) return m < W1 ? afpvec4(c[m / 4]) : afpvec4(0);
    const uint e = boff(l) + m;
#if SFP_PER_UVEC4 == 8
    const uvec4 bw = b[e / 8];
    return (e % 8 == 0) ? sfp_lo(bw) : sfp_hi(bw);
#else
    return sfp_4(b[e / 4]);
#endif
}

// 8 outputs of one row at column m0 (a multiple of 8) to y, if the item exists.
void store_out8(uint r, uint m0, afpvec4 lo, afpvec4 hi) {
    const uint i = item(r);
    if (i >= p.n || m0 >= p.ys) return;
    const uint row = row_of(i);
#if SFP_PER_UVEC4 == 8
    y[(row * p.ys + m0) / 8] = sfp_pack8(lo, hi);
#else
    y[(row * p.ys + m0) / 4] = sfp_pack4(lo);
    if (m0 + 4 < p.ys) y[(row * p.ys + m0) / 4 + 1] = sfp_pack4(hi);
#endif
}

#if !defined(NBF_MATRIX)
// ---------------------------------------------------------------- default
#define AW (AMAX / SFP_PER_UVEC4) // words per activation row
#define SW (MPMAX / SFP_PER_UVEC4) // words per k row of the weight slice
shared uvec4 act_a[TR * AW];
shared uvec4 act_b[TR * AW];
shared uvec4 wsl[KS * SW];

afpvec4 acc[RT][MT / 4];

uint woff(uint l) {
    uint o = 0;
    for (uint j = 0; j < l; j++) o += k8(j) * mp(j) / SFP_PER_UVEC4;
    return o;
}

void stage_input() {
    const uint WG = gl_WorkGroupSize.x;
    const uint xw = k8(0) / SFP_PER_UVEC4;
    const uint xwords = p.xs / SFP_PER_UVEC4;
    for (uint e = gl_LocalInvocationID.x; e < TR * xw; e += WG) {
        const uint r = e / xw, cw = e % xw;
        act_a[r * AW + cw] = texelFetch(x, int(row_of(item(r)) * xwords + cw));
    }
}

#if SFP_PER_UVEC4 == 8
#define LOAD8(SRC, r, k, lo, hi)                                                         \
    const uvec4 t_ = SRC[(r) * AW + (k) / 8];                                            \
    const afpvec4 lo = sfp_lo(t_), hi = sfp_hi(t_);
#define STORE16(DST, r, blk, o)                                                          \
    [[unroll]] for (uint cw = 0; cw < 2; cw++) DST[(r) * AW + (blk) * 2 + cw] = sfp_pack8(o[2 * cw], o[2 * cw + 1]);
#else
#define LOAD8(SRC, r, k, lo, hi)                                                         \
    const afpvec4 lo = sfp_4(SRC[(r) * AW + (k) / 4]), hi = sfp_4(SRC[(r) * AW + (k) / 4 + 1]);
#define STORE16(DST, r, blk, o)                                                          \
    [[unroll]] for (uint cw = 0; cw < 4; cw++) DST[(r) * AW + (blk) * 4 + cw] = sfp_pack4(o[cw]);
#endif

// One layer from SRC to DST (or, the last one, to y). The loops around the
// barriers run the same number of times in every invocation.
#define LAYER(SRC, DST, l)                                                               \
    {                                                                                    \
        const uint WG = gl_WorkGroupSize.x;                                              \
        const uint nblk = mp(l) / MT, ntile = (TR / RT) * nblk, kw = k8(l);              \
        const bool last = (l) == NL - 1;                                                 \
        const uint act = last ? ACT_O : ACT_H;                                           \
        for (uint t0 = 0; t0 < ntile; t0 += WG) {                                        \
            const uint t = t0 + gl_LocalInvocationID.x;                                  \
            const bool busy = t < ntile;                                               \
            const uint blk = t % nblk, r0 = (t / nblk) * RT;                             \
            [[unroll]] for (uint r = 0; r < RT; r++)                                     \
                [[unroll]] for (uint q = 0; q < MT / 4; q++) acc[r][q] = afpvec4(0);     \
            for (uint ks = 0; ks < kw; ks += KS) {                                       \
                const uint kn = min(KS, kw - ks), wrow = nblk * WPK;                     \
                barrier();                                                               \
                for (uint e = gl_LocalInvocationID.x; e < kn * wrow; e += WG) {          \
                    const uint k = e / wrow, rem = e % wrow;                             \
                    const uint bb = rem / WPK, cw = rem % WPK;                           \
                    wsl[k * SW + rem] = w[woff(l) + (bb * kw + ks + k) * WPK + cw];      \
                }                                                                        \
                barrier();                                                               \
                if (busy) {                                                            \
                    for (uint kk = 0; kk < kn; kk += 8) {                                \
                        afp xv[RT][8];                                                   \
                        [[unroll]] for (uint r = 0; r < RT; r++) {                       \
                            LOAD8(SRC, r0 + r, ks + kk, lo, hi)                          \
                            xv[r] = afp[8](lo.x, lo.y, lo.z, lo.w, hi.x, hi.y, hi.z, hi.w); \
                        }                                                                \
                        [[unroll]] for (uint j = 0; j < 8; j++) {                        \
                            [[unroll]] for (uint cw = 0; cw < WPK; cw++) {               \
                                const uvec4 word = wsl[(kk + j) * SW + blk * WPK + cw];  \
                                FMA_WORD(word, cw, xv, j)                                \
                            }                                                            \
                        }                                                                \
                    }                                                                    \
                }                                                                        \
            }                                                                            \
            if (busy) {                                                                \
                afpvec4 bq[MT / 4];                                                      \
                [[unroll]] for (uint q = 0; q < MT / 4; q++) bq[q] = bias4(l, blk * MT + q * 4); \
                [[unroll]] for (uint r = 0; r < RT; r++) {                               \
                    afpvec4 o[MT / 4];                                                   \
                    [[unroll]] for (uint q = 0; q < MT / 4; q++)                         \
                        o[q] = sfp_saturate(activate(acc[r][q] + bq[q], act, p.slope), saturated); \
                    if (last) {                                                          \
                        store_out8(r0 + r, blk * MT, o[0], o[1]);                        \
                        store_out8(r0 + r, blk * MT + 8, o[2], o[3]);                    \
                    } else {                                                             \
                        STORE16(DST, r0 + r, blk, o)                                     \
                    }                                                                    \
                }                                                                        \
            }                                                                            \
        }                                                                                \
    }

#if SFP_PER_UVEC4 == 8
#define FMA_WORD(word, cw, xv, j)                                                        \
    {                                                                                    \
        const afpvec4 w0 = sfp_lo(word), w1 = sfp_hi(word);                              \
        [[unroll]] for (uint r = 0; r < RT; r++) {                                       \
            acc[r][2 * cw] += xv[r][j] * w0;                                             \
            acc[r][2 * cw + 1] += xv[r][j] * w1;                                         \
        }                                                                                \
    }
#else
#define FMA_WORD(word, cw, xv, j)                                                        \
    {                                                                                    \
        const afpvec4 w0 = sfp_4(word);                                                  \
        [[unroll]] for (uint r = 0; r < RT; r++) acc[r][cw] += xv[r][j] * w0;            \
    }
#endif

#else
// ---------------------------------------------------------------- matrix
#define AS (AMAX + 8) // halves per activation row (the pad staggers rows across banks)
#define NSG (gl_WorkGroupSize.x / 32)
shared float16_t act_a[TR * AS];
shared float16_t act_b[TR * AS];
// One 16 x 16 fp32 accumulator per 32 invocations, row-major.
shared float scratch[NSG * 256];

uint woff(uint l) {
    uint o = 0;
    for (uint j = 0; j < l; j++) o += k16(j) * mp(j);
    return o;
}

void stage_input() {
    const uint WG = gl_WorkGroupSize.x;
    const uint xw = k8(0) / 8, kw = k16(0) / 8; // words read, words kept (zero pad to 16)
    const uint xwords = p.xs / 8;
    for (uint e = gl_LocalInvocationID.x; e < TR * kw; e += WG) {
        const uint r = e / kw, cw = e % kw;
        f16vec4 lo = f16vec4(0), hi = f16vec4(0);
        if (cw < xw) {
            const uvec4 t = texelFetch(x, int(row_of(item(r)) * xwords + cw));
            lo = f16vec4(unpackFloat2x16(t.x), unpackFloat2x16(t.y));
            hi = f16vec4(unpackFloat2x16(t.z), unpackFloat2x16(t.w));
        }
        const uint o = r * AS + cw * 8;
        [[unroll]] for (uint j = 0; j < 4; j++) {
            act_a[o + j] = lo[j];
            act_a[o + 4 + j] = hi[j];
        }
    }
}

#if defined(NBF_COOPMAT)
#define SG_ID gl_SubgroupID
#define SG_COUNT gl_NumSubgroups
#define SG_LANE gl_SubgroupInvocationID
#define SG_SIZE gl_SubgroupSize
#define CM_ACC fcoopmatNV<32, gl_ScopeSubgroup, 16, 16>
#define CM_A fcoopmatNV<16, gl_ScopeSubgroup, 16, 16>
#define CM_ZERO(a) a = CM_ACC(0.0)
#define CM_MMA(a, SRC, aoff, astride, boff, bstride)                                     \
    {                                                                                    \
        CM_A ma, mb;                                                                     \
        coopMatLoadNV(ma, SRC, aoff, astride, false);                                    \
        coopMatLoadNV(mb, w, boff, bstride, false);                                      \
        a = coopMatMulAddNV(ma, mb, a);                                                  \
    }
#define CM_STORE(a, off) coopMatStoreNV(a, scratch, off, 16, false)
// The accumulator's fragment layout is the driver's: the whole subgroup's
// stores must land before any invocation reads the scratch back.
#define CM_SYNC()                                                                        \
    {                                                                                    \
        subgroupMemoryBarrierShared();                                                   \
        subgroupBarrier();                                                               \
    }
#else
// Emulation: invocation `lane` of a 32-group owns row lane / 2, columns
// (lane % 2) * 8 .. + 8 of the tile, which is also what it finishes in the
// epilogue: no exchange, no barrier.
#define SG_ID (gl_LocalInvocationID.x / 32)
#define SG_COUNT NSG
#define SG_LANE (gl_LocalInvocationID.x % 32)
#define SG_SIZE 32
#define CM_ACC float[8]
#define CM_ZERO(a) [[unroll]] for (uint j = 0; j < 8; j++) a[j] = 0.0
#define CM_MMA(a, SRC, aoff, astride, boff, bstride)                                     \
    {                                                                                    \
        const uint ar = (aoff) + (SG_LANE / 2) * (astride);                              \
        const uint bc = (boff) + (SG_LANE % 2) * 8;                                      \
        [[unroll]] for (uint kk = 0; kk < 16; kk++) {                                    \
            const float av = float(SRC[ar + kk]);                                        \
            [[unroll]] for (uint j = 0; j < 8; j++) a[j] += av * float(w[bc + kk * (bstride) + j]); \
        }                                                                                \
    }
#define CM_STORE(a, off)                                                                 \
    [[unroll]] for (uint j = 0; j < 8; j++) scratch[(off) + (SG_LANE / 2) * 16 + (SG_LANE % 2) * 8 + j] = a[j]
#define CM_SYNC()
#endif

#define LAYER(SRC, DST, l)                                                               \
    {                                                                                    \
        const uint nrt = TR / 16, mpl = mp(l), ntile = nrt * (mpl / 16), kw = k16(l);    \
        const bool last = (l) == NL - 1;                                                 \
        const uint act = last ? ACT_O : ACT_H;                                           \
        const uint sc = SG_ID * 256;                                                     \
        for (uint t = SG_ID; t < ntile; t += SG_COUNT) {                                 \
            const uint rt = t % nrt, ct = t / nrt;                                       \
            CM_ACC acc;                                                                  \
            CM_ZERO(acc);                                                                \
            for (uint k = 0; k < kw; k += 16)                                            \
                CM_MMA(acc, SRC, rt * 16 * AS + k, AS, woff(l) + k * mpl + ct * 16, mpl); \
            CM_STORE(acc, sc);                                                           \
            CM_SYNC();                                                                   \
            for (uint wd = SG_LANE; wd < 32; wd += SG_SIZE) {                            \
                const uint r = wd / 2, c0 = (wd % 2) * 8, m = ct * 16 + c0;              \
                afpvec4 o[2];                                                            \
                [[unroll]] for (uint h = 0; h < 2; h++) {                                \
                    const vec4 s = vec4(scratch[sc + r * 16 + c0 + 4 * h],               \
                                        scratch[sc + r * 16 + c0 + 4 * h + 1],           \
                                        scratch[sc + r * 16 + c0 + 4 * h + 2],           \
                                        scratch[sc + r * 16 + c0 + 4 * h + 3]);          \
                    o[h] = sfp_saturate(activate(afpvec4(s) + bias4(l, m + 4 * h), act, p.slope), saturated); \
                }                                                                        \
                if (last) {                                                              \
                    store_out8(rt * 16 + r, m, o[0], o[1]);                              \
                } else {                                                                 \
                    const uint d = (rt * 16 + r) * AS + m;                               \
                    [[unroll]] for (uint j = 0; j < 4; j++) {                            \
                        DST[d + j] = float16_t(o[0][j]);                                 \
                        DST[d + 4 + j] = float16_t(o[1][j]);                             \
                    }                                                                    \
                }                                                                        \
            }                                                                            \
            CM_SYNC();                                                                   \
        }                                                                                \
        barrier();                                                                       \
    }
#endif

void main() {
    stage_input();
#if defined(NBF_MATRIX)
    barrier();
#endif
    LAYER(act_a, act_b, 0)
    if (NL > 1) LAYER(act_b, act_a, 1)
    if (NL > 2) LAYER(act_a, act_b, 2)
    if (NL > 3) LAYER(act_b, act_a, 3)
    if (NL > 4) LAYER(act_a, act_b, 4)
    if (saturated != 0) atomicAdd(stats.saturated, saturated);
}
