#version 450
// Dense layer y = act(W x + b) over a batch of N rows (one row per invocation).
//
// Why this shape (see DESIGN.md §5): on lavapipe a load at a lane-varying
// address is a scalar loop over the lanes, while a lane-uniform load is one
// scalar load plus a broadcast.  So every invocation owns one row and MT
// outputs; the rows' x values are the only lane-varying loads (one uvec4 = 8
// values per load, reused MT times), and the weights are read at addresses
// that are the same for every lane, from a KTxMT tile that the workgroup
// converts once from fp16 to the arithmetic type in shared memory.
//
// Layouts (elements of the storage type; the Rust launcher packs them):
//   x  [N][xs]   rows, xs a multiple of 8, columns K..xs-1 zero (finite)
//   y  [N][ys]   rows, ys a multiple of 8; columns M..ys-1 are written as act(0)=0
//   w  [K][MP]   W transposed (k-major), MP = M rounded up to MT, zero padded
//   b  [MP]      bias, zero padded
// Workgroups: x covers rows (local_size_x rows each), y covers MT-wide output blocks.
#extension GL_GOOGLE_include_directive : require
#include "precision.glsl"

#define MT 16   // outputs per invocation: 16 accumulators stay in registers
#define KT 128  // k-depth of the shared weight tile (MT*KT*4 bytes = 8 KiB)
#define ACT_NONE 1
#define ACT_RELU 2
#define ACT_LEAKY 3

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint K_SC = 0;   // 0: take p.k
layout(constant_id = 2) const uint M_SC = 0;   // 0: take p.m
layout(constant_id = 3) const uint ACT_SC = 0; // 0: take p.act

layout(binding = 0) readonly buffer X { uvec4 x[]; };
layout(binding = 1) writeonly buffer Y { uvec4 y[]; };
layout(binding = 2) readonly buffer W { uvec4 w[]; };
layout(binding = 3) readonly buffer B { uvec4 b[]; };

layout(push_constant) uniform P {
    uint n;      // rows in this dispatch
    uint k;
    uint m;
    uint xs;     // x row stride (elements)
    uint ys;     // y row stride (elements)
    uint act;
    float slope; // LeakyReLU negative slope
} p;

shared lfpvec4 sw[KT * MT / 4];

afpvec4 activate(afpvec4 v, uint act) {
    if (act == ACT_RELU) return max(v, afpvec4(0));
    if (act == ACT_LEAKY) return mix(v * afp(p.slope), v, greaterThanEqual(v, afpvec4(0)));
    return v;
}

void main() {
    const uint K = psc(K_SC, k);
    const uint M = psc(M_SC, m);
    const uint ACT = psc(ACT_SC, act);
    const uint MP = (M + MT - 1) / MT * MT;
    const uint row = gl_GlobalInvocationID.x;
    const uint m0 = gl_WorkGroupID.y * MT;
    // Rows past N compute on the last row (no divergent branch in the loop) and never store.
    const uint rrow = min(row, p.n - 1);

    afpvec4 acc[MT / 4];
    for (uint q = 0; q < MT / 4; q++) acc[q] = afpvec4(0);

    for (uint k0 = 0; k0 < K; k0 += KT) {
        barrier(); // the previous tile has been consumed
        // Cooperative tile load: KT x MT elements, SFP_PER_UVEC4 per word.
        const uint words_per_k = MT / SFP_PER_UVEC4;
        for (uint i = gl_LocalInvocationID.x; i < KT * words_per_k; i += gl_WorkGroupSize.x) {
            const uint kk = i / words_per_k;
            const uint c = i % words_per_k;
            const uint kg = k0 + kk;
            const uvec4 word = kg < K ? w[(kg * MP + m0) / SFP_PER_UVEC4 + c] : uvec4(0);
#if SFP_PER_UVEC4 == 8
            sw[kk * (MT / 4) + c * 2] = lfpvec4(sfp_lo(word));
            sw[kk * (MT / 4) + c * 2 + 1] = lfpvec4(sfp_hi(word));
#else
            sw[kk * (MT / 4) + c] = lfpvec4(sfp_4(word));
#endif
        }
        barrier();

        // Columns K..round_up(K,8) of x are zero and the tile is zero there too.
        const uint kend = min(uint(KT), K - k0);
        for (uint kk = 0; kk < kend; kk += 8) {
            const uint xi = rrow * p.xs + k0 + kk;
#if SFP_PER_UVEC4 == 8
            const uvec4 xw = x[xi / 8];
            const afpvec4 xa = sfp_lo(xw);
            const afpvec4 xb = sfp_hi(xw);
#else
            const afpvec4 xa = sfp_4(x[xi / 4]);
            const afpvec4 xb = sfp_4(x[xi / 4 + 1]);
#endif
            const afp xv[8] = afp[8](xa.x, xa.y, xa.z, xa.w, xb.x, xb.y, xb.z, xb.w);
            for (uint j = 0; j < 8; j++) {
                for (uint q = 0; q < MT / 4; q++) {
                    acc[q] += xv[j] * afpvec4(sw[(kk + j) * (MT / 4) + q]);
                }
            }
        }
    }

    // Epilogue: bias, activation, store MT outputs (only columns < ys).
    for (uint q = 0; q < MT / 4; q++) {
#if SFP_PER_UVEC4 == 8
        const uvec4 bw = b[(m0 + q * 4) / 8];
        const afpvec4 bias = (q % 2 == 0) ? sfp_lo(bw) : sfp_hi(bw);
#else
        const afpvec4 bias = sfp_4(b[(m0 + q * 4) / 4]);
#endif
        acc[q] = activate(acc[q] + bias, ACT);
    }
    if (row < p.n) {
#if SFP_PER_UVEC4 == 8
        for (uint c = 0; c < MT / 8; c++) {
            const uint mc = m0 + c * 8;
            if (mc < p.ys) y[(row * p.ys + mc) / 8] = sfp_pack8(acc[2 * c], acc[2 * c + 1]);
        }
#else
        for (uint c = 0; c < MT / 4; c++) {
            const uint mc = m0 + c * 4;
            if (mc < p.ys) y[(row * p.ys + mc) / 4] = sfp_pack4(acc[c]);
        }
#endif
    }
}
