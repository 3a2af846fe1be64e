#version 450
// Dense layer y = act(W x + b) over a batch of N rows.
//
// Why this shape (measured on lavapipe, docs/architecture.md): inside a loop every
// buffer load, lane-uniform or not, costs about as much as a gather (60-80
// cycles per uvec4 for 8 lanes), while ALU work, and even spilled registers,
// are cheap. So each invocation owns R rows x MT outputs (128 accumulators,
// which LLVM partly spills to the stack: still far cheaper than reloading),
// and every loaded word feeds as many FMAs as possible:
//   - x arrives by texel fetch (a plain gather, ~2x cheaper than an SSBO
//     gather) of 8 halves per fetch, each reused for MT outputs;
//   - W arrives from a uniform buffer (one MT-wide block of W^T per
//     workgroup column), each word reused for R rows.
// Shape sweep on N=65536, K=384, M=256 (GFLOP/s per CPU-second, f16s):
// MT=8,R=4: 12.9; MT=16,R=4: 15.4; MT=16,R=8: 18.4; MT=32,R=8: 11.8.
//
// Layouts (elements of the storage type; the Rust launcher packs them):
//   x  [N][xs]     texel buffer (R32G32B32A32_UINT view), xs a multiple of 8,
//                  columns K..xs-1 zero (finite)
//   y  [N][ys]     ys a multiple of 8; columns M..ys-1 are written as act(0) = 0
//   w  [blocks][wbs words]  block j holds W^T[k][j*MT .. j*MT+MT) for k < K8
//                  (K rounded up to 8), zero padded; texel buffer (or SSBO);
//                  the binding starts at the dispatch's first block (p.block0),
//                  block j is gl_WorkGroupID.y
//   b  [MP]        bias, MP = M rounded up to MT, zero padded
// Workgroups: x covers rows (local_size_x * R each), y covers output blocks.
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#extension GL_EXT_control_flow_attributes : require
#include "precision.glsl"
#include "activation.glsl"

#define MT 16 // outputs per invocation (a multiple of 8)
#define R 8   // rows per invocation
#define WPK (MT / SFP_PER_UVEC4) // weight words per k

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint K_SC = 0;   // 0: take p.k
layout(constant_id = 2) const uint M_SC = 0;   // 0: take p.m
layout(constant_id = 3) const uint ACT_SC = 0; // 0: take p.act

layout(binding = 0) uniform utextureBuffer x;
layout(binding = 1) writeonly buffer Y { uvec4 y[]; };
// Values saturated on store (see sfp_saturate); the launcher reads and resets it.
layout(binding = 2) buffer Stats { uint saturated; } stats;
#if defined(NBF_W_SSBO)
// Fallback when a weight block exceeds maxTexelBufferElements.
layout(binding = 3) readonly buffer W { uvec4 w[]; };
#define WLOAD(i) w[i]
#else
layout(binding = 3) uniform utextureBuffer w;
#define WLOAD(i) texelFetch(w, int(i))
#endif
layout(binding = 4) readonly buffer B { uvec4 b[]; };

layout(push_constant) uniform P {
    uint n;      // rows in this dispatch
    uint k;
    uint m;
    uint xs;     // x row stride (elements)
    uint ys;     // y row stride (elements)
    uint act;
    float slope; // LeakyReLU negative slope
    uint block0; // first output block of this dispatch
    uint wbs;    // words per weight block
} p;

void main() {
    const uint K = psc(K_SC, k);
    const uint ACT = psc(ACT_SC, act);
    const uint K8 = (K + 7) / 8 * 8;
    const uint WG = gl_WorkGroupSize.x;
    const uint base = gl_WorkGroupID.x * WG * R + gl_LocalInvocationID.x;
    const uint m0 = (p.block0 + gl_WorkGroupID.y) * MT;
    const uint wb = gl_WorkGroupID.y * p.wbs;
    const uint xwords = p.xs / SFP_PER_UVEC4;

    // Rows past N compute on the last row (no divergence in the loop) and never store.
    uint rowt[R];
    [[unroll]] for (uint r = 0; r < R; r++) rowt[r] = min(base + r * WG, p.n - 1) * xwords;

    afpvec4 acc[R][MT / 4];
    [[unroll]] for (uint r = 0; r < R; r++)
        [[unroll]] for (uint q = 0; q < MT / 4; q++) acc[r][q] = afpvec4(0);

    for (uint kk = 0; kk < K8; kk += 8) {
        afp xv[R][8];
        [[unroll]] for (uint r = 0; r < R; r++) {
#if SFP_PER_UVEC4 == 8
            const uvec4 t = texelFetch(x, int(rowt[r] + kk / 8));
            const afpvec4 lo = sfp_lo(t), hi = sfp_hi(t);
#else
            const afpvec4 lo = sfp_4(texelFetch(x, int(rowt[r] + kk / 4)));
            const afpvec4 hi = sfp_4(texelFetch(x, int(rowt[r] + kk / 4 + 1)));
#endif
            xv[r] = afp[8](lo.x, lo.y, lo.z, lo.w, hi.x, hi.y, hi.z, hi.w);
        }
        [[unroll]] for (uint j = 0; j < 8; j++) {
            const uint wi = wb + (kk + j) * WPK;
            [[unroll]] for (uint c = 0; c < WPK; c++) {
                const uvec4 word = WLOAD(wi + c);
#if SFP_PER_UVEC4 == 8
                const afpvec4 w0 = sfp_lo(word), w1 = sfp_hi(word);
                [[unroll]] for (uint r = 0; r < R; r++) {
                    acc[r][2 * c] += xv[r][j] * w0;
                    acc[r][2 * c + 1] += xv[r][j] * w1;
                }
#else
                const afpvec4 w0 = sfp_4(word);
                [[unroll]] for (uint r = 0; r < R; r++) acc[r][c] += xv[r][j] * w0;
#endif
            }
        }
    }

    // Epilogue: bias, activation, store MT outputs per row (only columns < ys).
    afpvec4 bias[MT / 4];
    [[unroll]] for (uint q = 0; q < MT / 4; q++) {
#if SFP_PER_UVEC4 == 8
        const uvec4 bw = b[(m0 + q * 4) / 8];
        bias[q] = (q % 2 == 0) ? sfp_lo(bw) : sfp_hi(bw);
#else
        bias[q] = sfp_4(b[(m0 + q * 4) / 4]);
#endif
    }
    uint saturated = 0;
    [[unroll]] for (uint r = 0; r < R; r++) {
        const uint row = base + r * WG;
        if (row < p.n) {
            afpvec4 o[MT / 4];
            [[unroll]] for (uint q = 0; q < MT / 4; q++) {
                o[q] = activate(acc[r][q] + bias[q], ACT, p.slope);
                // Only columns < M count: padding columns are act(0) = 0 anyway.
                o[q] = sfp_saturate(o[q], saturated);
            }
#if SFP_PER_UVEC4 == 8
            [[unroll]] for (uint c = 0; c < MT / 8; c++) {
                const uint mc = m0 + c * 8;
                if (mc < p.ys) y[(row * p.ys + mc) / 8] = sfp_pack8(o[2 * c], o[2 * c + 1]);
            }
#else
            [[unroll]] for (uint c = 0; c < MT / 4; c++) {
                const uint mc = m0 + c * 4;
                if (mc < p.ys) y[(row * p.ys + mc) / 4] = sfp_pack4(o[c]);
            }
#endif
        }
    }
    if (saturated != 0) atomicAdd(stats.saturated, saturated);
}
