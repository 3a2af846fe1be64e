#version 450
// 2D convolution (or transposed convolution) over a batch of maps as an
// implicit GEMM, with bias and activation fused, octahedral wrap (or zero)
// padding, optional mu-law compression of the input (first encoder layer),
// and optional latent layouts of the output (last encoder layer) or of the
// input (first decoder layer).
//
// Transposed: output (oy, ox) gathers input (iy, ix) where iy*S - P + ky = oy
// (PyTorch's ConvTranspose2d, outputs outside the map cropped): per tap only
// the pixels of one parity find an input, the others contribute zero. That
// does S*S times the useful work, acceptable for the decoder (reconstruction
// and training only, never in shading).
//
// Same register blocking as dense.comp, for the same reasons (docs/architecture.md):
// an invocation owns R output pixels x MT output channels; per kernel tap it
// gathers each pixel's input texel (8 channels per fetch, channels-last) and
// reads the weights at lane-uniform texels, each word reused for R pixels.
//
// Layouts (storage-type elements):
//   x  [B][H][W][cs_in] texel buffer, cs_in = Cin rounded up to 8, zero padded
//   y  map mode:    [B][Ho][Wo][cs_out], cs_out = Cout rounded up to 8 (padding
//                   channels written as act(0) = 0)
//      latent mode: [B][ls] with element (oy*Wo + ox)*Cout + co of map b at
//                   b*ls + ...: the row layout the MLP kernels read (HWC order)
//   w  [blocks][K*K][cs_in][MT] texel buffer: block j = output channels
//      j*MT..j*MT+MT, W[co][ci][ky][kx] at ((ky*K + kx)*cs_in + ci)*MT + co%MT
//   b  [blocks*MT] bias
// Octahedral wrap (docs/architecture.md, "The sphere") on the texel grid of a square map:
//   (-1-i, j) -> (i, N-1-j), (N+i, j) -> (N-1-i, N-1-j), same for rows.
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#extension GL_EXT_control_flow_attributes : require
#include "precision.glsl"
#include "activation.glsl"
#if SFP_PER_UVEC4 == 8
#extension GL_EXT_shader_16bit_storage : require
#endif

#define R 8
#define MT 16
#define WPT (MT / SFP_PER_UVEC4) // weight words per (tap, input channel)

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint CIN = 8;
layout(constant_id = 2) const uint COUT = 8;
layout(constant_id = 3) const uint KS = 4;     // kernel size
layout(constant_id = 4) const uint STRIDE = 2;
layout(constant_id = 5) const uint PAD = 1;
layout(constant_id = 6) const uint WRAP = 1;   // 1: octahedral wrap padding, 0: zeros
layout(constant_id = 7) const uint ACT = ACT_LEAKY;
layout(constant_id = 8) const uint MU_LAW = 0; // 1: x -> ln(1 + mu x) / ln(1 + mu) on load
layout(constant_id = 9) const uint LATENT = 0; // 1: latent output layout
layout(constant_id = 10) const uint TRANSPOSED = 0;
layout(constant_id = 11) const uint LATENT_IN = 0; // 1: input rows are latents (scalar loads)

layout(binding = 0) uniform utextureBuffer x;
#if SFP_PER_UVEC4 == 8
layout(binding = 1) readonly buffer Xl { float16_t xl[]; };
layout(binding = 2) writeonly buffer Y { uvec4 y[]; };
layout(binding = 3) writeonly buffer Yl { float16_t yl[]; };
#else
layout(binding = 1) readonly buffer Xl { float xl[]; };
layout(binding = 2) writeonly buffer Y { uvec4 y[]; };
layout(binding = 3) writeonly buffer Yl { float yl[]; };
#endif
layout(binding = 4) buffer Stats { uint saturated; } stats;
layout(binding = 5) uniform utextureBuffer w;
layout(binding = 6) readonly buffer B { uvec4 b[]; };

layout(push_constant) uniform P {
    uint n;     // output pixels in this dispatch (maps * Ho * Wo)
    uint h;     // input map size
    uint wd;
    uint ho;    // output map size
    uint wo;
    uint ls;    // latent row stride (elements): of y (LATENT) or of x (LATENT_IN)
    float slope;
    float mu;
} p;

// Input texel index of (map, iy, ix) (element index with LATENT_IN), or -1
// for a tap that reads nothing (zero padding, or no input for a transposed tap).
int tap_texel(uint map, int iy, int ix) {
    const int hh = int(p.h), ww = int(p.wd);
    if (TRANSPOSED != 0) {
        // (iy, ix) are oy + P - ky etc.: an input exists where they divide by S.
        if (iy < 0 || ix < 0 || iy % int(STRIDE) != 0 || ix % int(STRIDE) != 0) return -1;
        iy /= int(STRIDE);
        ix /= int(STRIDE);
        if (iy >= hh || ix >= ww) return -1;
    } else if (WRAP != 0) {
        [[unroll]] for (int it = 0; it < 2; it++) {
            if (ix < 0) { ix = -1 - ix; iy = hh - 1 - iy; }
            else if (ix >= ww) { ix = 2 * ww - 1 - ix; iy = hh - 1 - iy; }
            if (iy < 0) { iy = -1 - iy; ix = ww - 1 - ix; }
            else if (iy >= hh) { iy = 2 * hh - 1 - iy; ix = ww - 1 - ix; }
        }
    } else if (ix < 0 || iy < 0 || ix >= ww || iy >= hh) {
        return -1;
    }
    if (LATENT_IN != 0) return int(map * p.ls + (uint(iy) * p.wd + uint(ix)) * CIN);
    const uint cs = (CIN + 7) / 8 * 8;
    return int(((map * p.h + uint(iy)) * p.wd + uint(ix)) * (cs / SFP_PER_UVEC4));
}

afpvec4 mu_law(afpvec4 v) {
    // Inputs are non-negative radiance; anything below 0 is treated as 0.
    return afpvec4(log(1.0 + p.mu * max(vec4(v), vec4(0))) / log(1.0 + p.mu));
}

void main() {
    const uint CS = (CIN + 7) / 8 * 8;
    const uint WG = gl_WorkGroupSize.x;
    const uint base = gl_WorkGroupID.x * WG * R + gl_LocalInvocationID.x;
    const uint blk = gl_WorkGroupID.y;
    const uint m0 = blk * MT;
    const uint per_map = p.ho * p.wo;

    uint map[R];
    int oy[R], ox[R];
    [[unroll]] for (uint r = 0; r < R; r++) {
        const uint i = min(base + r * WG, p.n - 1);
        map[r] = i / per_map;
        const uint rem = i % per_map;
        oy[r] = int(rem / p.wo);
        ox[r] = int(rem % p.wo);
    }

    afpvec4 acc[R][MT / 4];
    [[unroll]] for (uint r = 0; r < R; r++)
        [[unroll]] for (uint q = 0; q < MT / 4; q++) acc[r][q] = afpvec4(0);

    const uint wblock = blk * KS * KS * CS * WPT;
    for (uint tap = 0; tap < KS * KS; tap++) {
        const int ky = int(tap / KS), kx = int(tap % KS);
        int t[R];
        [[unroll]] for (uint r = 0; r < R; r++) {
            if (TRANSPOSED != 0)
                t[r] = tap_texel(map[r], oy[r] + int(PAD) - ky, ox[r] + int(PAD) - kx);
            else
                t[r] = tap_texel(map[r], oy[r] * int(STRIDE) - int(PAD) + ky, ox[r] * int(STRIDE) - int(PAD) + kx);
        }
        for (uint c8 = 0; c8 < CS; c8 += 8) {
            afp xv[R][8];
            [[unroll]] for (uint r = 0; r < R; r++) {
                afpvec4 lo, hi;
                if (LATENT_IN != 0) {
                    // Channels c8.. of a latent pixel: scalar loads (the decoder's
                    // first layer only, a few channels).
                    afp v[8];
                    [[unroll]] for (uint c = 0; c < 8; c++)
                        v[c] = (t[r] < 0 || c8 + c >= CIN) ? afp(0) : afp(xl[t[r] + int(c8 + c)]);
                    lo = afpvec4(v[0], v[1], v[2], v[3]);
                    hi = afpvec4(v[4], v[5], v[6], v[7]);
                } else {
#if SFP_PER_UVEC4 == 8
                    const uvec4 tx = t[r] < 0 ? uvec4(0) : texelFetch(x, t[r] + int(c8 / 8));
                    lo = sfp_lo(tx);
                    hi = sfp_hi(tx);
#else
                    lo = t[r] < 0 ? afpvec4(0) : sfp_4(texelFetch(x, t[r] + int(c8 / 4)));
                    hi = t[r] < 0 ? afpvec4(0) : sfp_4(texelFetch(x, t[r] + int(c8 / 4) + 1));
#endif
                }
                if (MU_LAW != 0) {
                    lo = mu_law(lo);
                    hi = mu_law(hi);
                }
                xv[r] = afp[8](lo.x, lo.y, lo.z, lo.w, hi.x, hi.y, hi.z, hi.w);
            }
            const uint wi = wblock + (tap * CS + c8) * WPT;
            [[unroll]] for (uint j = 0; j < 8; j++) {
                [[unroll]] for (uint cw = 0; cw < WPT; cw++) {
                    const uvec4 word = texelFetch(w, int(wi + j * WPT + cw));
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
    }

    afpvec4 bias[MT / 4];
    [[unroll]] for (uint q = 0; q < MT / 4; q++) {
#if SFP_PER_UVEC4 == 8
        const uvec4 bw = b[(m0 + q * 4) / 8];
        bias[q] = (q % 2 == 0) ? sfp_lo(bw) : sfp_hi(bw);
#else
        bias[q] = sfp_4(b[(m0 + q * 4) / 4]);
#endif
    }
    const uint CSO = (COUT + 7) / 8 * 8;
    uint saturated = 0;
    [[unroll]] for (uint r = 0; r < R; r++) {
        const uint i = base + r * WG;
        if (i >= p.n) continue;
        afpvec4 o[MT / 4];
        [[unroll]] for (uint q = 0; q < MT / 4; q++) o[q] = sfp_saturate(activate(acc[r][q] + bias[q], ACT, p.slope), saturated);
        if (LATENT != 0) {
            const uint e0 = map[r] * p.ls + (uint(oy[r]) * p.wo + uint(ox[r])) * COUT;
            [[unroll]] for (uint q = 0; q < MT / 4; q++)
                [[unroll]] for (uint c = 0; c < 4; c++) {
                    const uint co = m0 + q * 4 + c;
#if SFP_PER_UVEC4 == 8
                    if (co < COUT) yl[e0 + co] = float16_t(o[q][c]);
#else
                    if (co < COUT) yl[e0 + co] = float(o[q][c]);
#endif
                }
        } else {
#if SFP_PER_UVEC4 == 8
            [[unroll]] for (uint cw = 0; cw < MT / 8; cw++) {
                const uint mc = m0 + cw * 8;
                if (mc < CSO) y[(i * CSO + mc) / 8] = sfp_pack8(o[2 * cw], o[2 * cw + 1]);
            }
#else
            [[unroll]] for (uint cw = 0; cw < MT / 4; cw++) {
                const uint mc = m0 + cw * 4;
                if (mc < CSO) y[(i * CSO + mc) / 4] = sfp_pack4(o[cw]);
            }
#endif
        }
    }
    if (saturated != 0) atomicAdd(stats.saturated, saturated);
}
