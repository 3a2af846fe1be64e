#version 450
// Fully fused MLP (after tiny-cuda-nn's fully_fused_mlp): every invocation
// takes R rows through all layers; the activations of every layer stay in the
// invocation's private arrays (registers, spilled to the stack on lavapipe),
// weights are streamed from memory at lane-uniform addresses, and only the
// last layer's outputs are written.
//
// Why private arrays rather than shared memory: on lavapipe shared-memory
// loads cost as much as any gather and barriers are coroutine switches, while
// an invocation that owns whole rows needs no exchange at all: it computes
// every output block of a layer before the next layer starts. Per layer the
// inner loop is the dense kernel's (R rows x MT outputs, 8 k per step).
//
// Layer 0's bias comes from `c` (fp32): the launcher binds either b0, or the
// first-layer light term c = W_L z_L + b0 computed once per frame, in which
// case layer 0 here holds only the per-pixel columns W_T (the first-layer split).
//
// Layouts (storage-type elements unless noted):
//   x    [N][xs] rows by texel fetch (R32G32B32A32_UINT), xs a multiple of 8, zero padded
//   idx  [n] u32 row indices when INDEXED: work item i reads x[idx[i]], writes y[idx[i]]
//   c    [W1] fp32 layer-0 bias (read up to W1)
//   y    [N][ys] ys a multiple of 8; columns W_L..ys-1 written as act(0) = 0
//   stats  one u32: values saturated on store (hidden or output)
//   w    texel buffer (or SSBO): layers one after another; layer l = blocks of
//        W_l^T [K8_l][MT], MP_l/MT blocks
//   b    biases of layers 1..NL-1, each padded to MP_l
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#extension GL_EXT_control_flow_attributes : require
#include "precision.glsl"
#include "activation.glsl"

#define MT 16 // outputs per block
#define WPK (MT / SFP_PER_UVEC4)

layout(local_size_x_id = 0) in;
// Shapes are specialization constants only: they size the private arrays.
layout(constant_id = 1) const uint NL = 1; // layers, 1..5
layout(constant_id = 2) const uint W0 = 8; // input width
layout(constant_id = 3) const uint W1 = 8;
layout(constant_id = 4) const uint W2 = 8;
layout(constant_id = 5) const uint W3 = 8;
layout(constant_id = 6) const uint W4 = 8;
layout(constant_id = 7) const uint W5 = 8;
layout(constant_id = 8) const uint ACT_H = ACT_LEAKY; // hidden activation
layout(constant_id = 9) const uint ACT_O = ACT_NONE;  // output activation
layout(constant_id = 10) const uint HMAX = 16;        // widest hidden layer, a multiple of 16
layout(constant_id = 11) const uint INDEXED = 0;
// Rows per invocation: 8 for large batches (weights reused over 8 rows); the
// launcher picks 1 for tiny ones (one light), where 8 rows x 64 invocations
// would compute 512 rows for one.
layout(constant_id = 12) const uint R = 8;

layout(binding = 0) uniform utextureBuffer x;
layout(binding = 1) readonly buffer Idx { uint idx[]; };
layout(binding = 2) readonly buffer C { vec4 c[]; };
layout(binding = 3) writeonly buffer Y { uvec4 y[]; };
// Values saturated on store, hidden or output (see sfp_saturate).
layout(binding = 4) buffer Stats { uint saturated; } stats;
#if defined(NBF_W_SSBO)
// Fallback when the weights exceed maxTexelBufferElements.
layout(binding = 5) readonly buffer W { uvec4 w[]; };
#define WLOAD(i) w[i]
#else
// Weights by texel fetch at lane-uniform texels: on lavapipe a texel fetch is
// a plain gather, an SSBO load a per-lane loop (measured on the DPI network:
// 960 ms with W in an SSBO, 679 ms as a texel buffer).
layout(binding = 5) uniform utextureBuffer w;
#define WLOAD(i) texelFetch(w, int(i))
#endif
layout(binding = 6) readonly buffer B { uvec4 b[]; };

layout(push_constant) uniform P {
    uint n;      // work items (rows, or entries of idx)
    uint xs;     // x row stride (elements)
    uint ys;     // y row stride (elements)
    float slope; // LeakyReLU negative slope
} p;

uint width(uint l) {
    return l == 0 ? W0 : l == 1 ? W1 : l == 2 ? W2 : l == 3 ? W3 : l == 4 ? W4 : W5;
}
uint k8(uint l) { return (width(l) + 7) / 8 * 8; }
uint mp(uint l) { return (width(l + 1) + MT - 1) / MT * MT; }
// Word offset of layer l's weights, element offset of layer l's bias (l >= 1).
uint woff(uint l) {
    uint o = 0;
    for (uint j = 0; j < l; j++) o += k8(j) * mp(j) / SFP_PER_UVEC4;
    return o;
}
uint boff(uint l) {
    uint o = 0;
    for (uint j = 1; j < l; j++) o += mp(j);
    return o;
}

// Hidden activations, in the storage format (8 halves or 4 floats per word):
// one private-array read per 8 inputs, like one texel fetch of x.
uvec4 ha[R][HMAX / SFP_PER_UVEC4];
uvec4 hb[R][HMAX / SFP_PER_UVEC4];
uint rowx[R]; // texel index of each row's start in x
uint rowy[R]; // output row (or ~0u: none)
uint saturated = 0;

afpvec4 acc[R][MT / 4];

// acc += W_l[blk] * (8 inputs per row starting at kk), inputs in xv.
void fma_step(uint l, uint blk, uint kk, afp xv[R][8]) {
    const uint wi0 = woff(l) + (blk * k8(l) + kk) * WPK;
    [[unroll]] for (uint j = 0; j < 8; j++) {
        [[unroll]] for (uint cw = 0; cw < WPK; cw++) {
            const uvec4 word = WLOAD(wi0 + j * WPK + cw);
#if SFP_PER_UVEC4 == 8
            const afpvec4 w0 = sfp_lo(word), w1 = sfp_hi(word);
            [[unroll]] for (uint r = 0; r < R; r++) {
                acc[r][2 * cw] += xv[r][j] * w0;
                acc[r][2 * cw + 1] += xv[r][j] * w1;
            }
#else
            const afpvec4 w0 = sfp_4(word);
            [[unroll]] for (uint r = 0; r < R; r++) acc[r][cw] += xv[r][j] * w0;
#endif
        }
    }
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

// The block's results: to the next layer's array, or (last layer) to y.
#if SFP_PER_UVEC4 == 8
#define STORE_HIDDEN(DST, r, blk, o)                                                     \
    [[unroll]] for (uint cw = 0; cw < MT / 8; cw++) DST[r][(blk) * (MT / 8) + cw] = sfp_pack8(o[2 * cw], o[2 * cw + 1]);
#define LOAD_HIDDEN(SRC, r, kk, lo, hi)                                                  \
    const uvec4 t = SRC[r][(kk) / 8];                                                    \
    const afpvec4 lo = sfp_lo(t), hi = sfp_hi(t);
#else
#define STORE_HIDDEN(DST, r, blk, o)                                                     \
    [[unroll]] for (uint cw = 0; cw < MT / 4; cw++) DST[r][(blk) * (MT / 4) + cw] = sfp_pack4(o[cw]);
#define LOAD_HIDDEN(SRC, r, kk, lo, hi)                                                  \
    const afpvec4 lo = sfp_4(SRC[r][(kk) / 4]), hi = sfp_4(SRC[r][(kk) / 4 + 1]);
#endif

#define FINISH_BLOCK(DST, l, blk)                                                        \
    {                                                                                    \
        const bool last = (l) == NL - 1;                                                 \
        const uint act = last ? ACT_O : ACT_H;                                           \
        afpvec4 bq[MT / 4];                                                              \
        [[unroll]] for (uint q = 0; q < MT / 4; q++) bq[q] = bias4(l, (blk) * MT + q * 4); \
        [[unroll]] for (uint r = 0; r < R; r++) {                                        \
            afpvec4 o[MT / 4];                                                           \
            [[unroll]] for (uint q = 0; q < MT / 4; q++)                                 \
                o[q] = sfp_saturate(activate(acc[r][q] + bq[q], act, p.slope), saturated);        \
            if (last) {                                                                  \
                if (rowy[r] != ~0u) store_out(rowy[r], (blk) * MT, o);                   \
            } else {                                                                     \
                STORE_HIDDEN(DST, r, blk, o)                                             \
            }                                                                            \
        }                                                                                \
    }

void store_out(uint row, uint m0, afpvec4 o[MT / 4]) {
#if SFP_PER_UVEC4 == 8
    [[unroll]] for (uint cw = 0; cw < MT / 8; cw++) {
        const uint mc = m0 + cw * 8;
        if (mc < p.ys) y[(row * p.ys + mc) / 8] = sfp_pack8(o[2 * cw], o[2 * cw + 1]);
    }
#else
    [[unroll]] for (uint cw = 0; cw < MT / 4; cw++) {
        const uint mc = m0 + cw * 4;
        if (mc < p.ys) y[(row * p.ys + mc) / 4] = sfp_pack4(o[cw]);
    }
#endif
}

void clear_acc() {
    [[unroll]] for (uint r = 0; r < R; r++)
        [[unroll]] for (uint q = 0; q < MT / 4; q++) acc[r][q] = afpvec4(0);
}

// Layer 0: inputs by texel fetch from x.
void layer_first() {
    for (uint blk = 0; blk < mp(0) / MT; blk++) {
        clear_acc();
        for (uint kk = 0; kk < k8(0); kk += 8) {
            afp xv[R][8];
            [[unroll]] for (uint r = 0; r < R; r++) {
#if SFP_PER_UVEC4 == 8
                const uvec4 t = texelFetch(x, int(rowx[r] + kk / 8));
                const afpvec4 lo = sfp_lo(t), hi = sfp_hi(t);
#else
                const afpvec4 lo = sfp_4(texelFetch(x, int(rowx[r] + kk / 4)));
                const afpvec4 hi = sfp_4(texelFetch(x, int(rowx[r] + kk / 4 + 1)));
#endif
                xv[r] = afp[8](lo.x, lo.y, lo.z, lo.w, hi.x, hi.y, hi.z, hi.w);
            }
            fma_step(0, blk, kk, xv);
        }
        FINISH_BLOCK(ha, 0, blk)
    }
}

// Hidden and output layers: inputs from a private array.
#define LAYER_FROM(SRC, DST, l)                                                          \
    for (uint blk = 0; blk < mp(l) / MT; blk++) {                                        \
        clear_acc();                                                                     \
        for (uint kk = 0; kk < k8(l); kk += 8) {                                         \
            afp xv[R][8];                                                                \
            [[unroll]] for (uint r = 0; r < R; r++) {                                    \
                LOAD_HIDDEN(SRC, r, kk, lo, hi)                                          \
                xv[r] = afp[8](lo.x, lo.y, lo.z, lo.w, hi.x, hi.y, hi.z, hi.w);          \
            }                                                                            \
            fma_step(l, blk, kk, xv);                                                    \
        }                                                                                \
        FINISH_BLOCK(DST, l, blk)                                                        \
    }

void main() {
    const uint WG = gl_WorkGroupSize.x;
    const uint base = gl_WorkGroupID.x * WG * R + gl_LocalInvocationID.x;
    const uint xwords = p.xs / SFP_PER_UVEC4;
    [[unroll]] for (uint r = 0; r < R; r++) {
        const uint i = base + r * WG;
        // Items past n compute on the last item (no divergence) and never store.
        const uint ic = min(i, p.n - 1);
        const uint row = INDEXED != 0 ? idx[ic] : ic;
        rowx[r] = row * xwords;
        rowy[r] = i < p.n ? row : ~0u;
    }
    layer_first();
    if (NL > 1) { LAYER_FROM(ha, hb, 1) }
    if (NL > 2) { LAYER_FROM(hb, ha, 2) }
    if (NL > 3) { LAYER_FROM(ha, hb, 3) }
    if (NL > 4) { LAYER_FROM(hb, ha, 4) }
    if (saturated != 0) atomicAdd(stats.saturated, saturated);
}
