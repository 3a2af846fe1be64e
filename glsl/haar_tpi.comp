#version 450
// Haar-wavelet triple product per pixel (the wavelet baseline's relighting
// shading): rgb[c] = ∫ L V B dω of the light's kept coefficients (dense, N²
// entries, the truncated ones 0) and the pixel's kept visibility and BRDF
// coefficients (sparse, sorted by index), by the Haar tripling theorem (Ng,
// Ramamoorthi, Hanrahan 2004) as nbf::basis::haar::tpi computes it. With ψ
// normalised over solid angle the non-zero terms are, all over sqrt(4π):
//   L0 V0 B0                                   (three scaling functions)
// + 2^l · x y z   the three distinct types on one square, one per function
// + x y · S       two equal wavelets times the third function's value over
//                 their square, S = its scaling + its coarser details whose
//                 squares contain it, each ±2^l' (haar::square_values).
// The light's S is the same for every pixel: the launcher precomputes it per
// square (the pyramid after the coefficients in `l`). A pixel's own are
// found by binary search in its sorted lists: per channel O(K log N log K)
// fetches, not the O(K²) of comparing the lists pairwise.
//
// Arithmetic is fp32 in every variant: the terms carry signs and weights up
// to 2^(log2 N - 1), and the kernel is bound by its index fetches, not ALU.
//
// Layouts:
//   vt, bt  [N][3][P8] values (storage type): slot 0 the scaling coefficient,
//           then the details sorted by index, then padding (value 0)
//   vi, bi  [N][3][P8] u16 indices (8 per texel): slot 0 holds 0, the padding
//           0xffff (above every index, so the sorted search ends there)
//   y       [N][8] rgb (Rows of 3 columns)
//   l       texels (r, g, b, 0) fp32 bits: [NMAP²] the light's coefficients,
//           then its square values: level l (0 .. log2 NMAP - 1) from
//           NMAP² + (4^l - 1)/3 on, 2^l × 2^l squares row-major
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#extension GL_EXT_control_flow_attributes : require
#include "precision.glsl"

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint P8 = 32;    // (index, value) slots per channel, padded to 8
layout(constant_id = 2) const uint NMAP = 128; // the maps' octahedral resolution (a power of two)

layout(binding = 0) uniform utextureBuffer vt;
layout(binding = 1) uniform utextureBuffer vi;
layout(binding = 2) uniform utextureBuffer bt;
layout(binding = 3) uniform utextureBuffer bi;
layout(binding = 4) writeonly buffer Y { uvec4 y[]; };
layout(binding = 5) buffer Stats { uint saturated; } stats;
layout(binding = 6) uniform utextureBuffer l;

layout(push_constant) uniform P { uint n; } p;

uint saturated = 0;
#include "rgb_out.glsl"

const uint PAD = 0xffffu;
const uint VIS = 0u, BRDF = 1u;

// Index and value of slot e of the visibility (which = VIS) or BRDF lists.
uint index_at(uint which, uint e) {
    const uvec4 w = which == VIS ? texelFetch(vi, int(e / 8u)) : texelFetch(bi, int(e / 8u));
    const uint word = w[(e / 2u) % 4u];
    return (e & 1u) == 0u ? word & 0xffffu : word >> 16;
}
float value_at(uint which, uint e) {
#if SFP_PER_UVEC4 == 8
    const uvec4 w = which == VIS ? texelFetch(vt, int(e / 8u)) : texelFetch(bt, int(e / 8u));
    const vec2 h = unpackHalf2x16(w[(e / 2u) % 4u]);
    return (e & 1u) == 0u ? h.x : h.y;
#else
    const uvec4 w = which == VIS ? texelFetch(vt, int(e / 4u)) : texelFetch(bt, int(e / 4u));
    return uintBitsToFloat(w[e % 4u]);
#endif
}

// The value of detail `target` (>= 1) in the list from slot `base` (0 when
// not kept): a binary search in 11 unrolled steps (P8 <= 2048, checked by the
// launcher) for the last slot whose index is below the target (slot 0's is
// 0; the padding's 0xffff is above every target).
//
// Why unrolled, and square_value's loops too: llvmpipe (lavapipe) ends every
// loop of an invocation silently once the invocation has run 65,535 loop
// iterations in all (Mesa gallivm's LP_MAX_TGSI_LOOP_ITERATIONS); searching
// in loops made 255 kept details run past it (wrong, partly zero frames).
// What still loops here is two passes over the kept details per channel.
// (Written out, not as [[unroll]] loops: the hint alone left llvmpipe
// counting their iterations.)
// Steps of 2^step >= P8 can never land inside the list: with P8 a
// specialization constant the driver drops them (5 steps for 31 details).
#define FIND_STEP(step)                                                          \
    if ((1u << (step)) < P8) {                                                   \
        const uint next = pos + (1u << (step));                                  \
        if (next < P8 && index_at(which, base + next) < target) pos = next;      \
    }
float find(uint which, uint base, uint target) {
    uint pos = 0u;
    FIND_STEP(10) FIND_STEP(9) FIND_STEP(8) FIND_STEP(7) FIND_STEP(6) FIND_STEP(5)
    FIND_STEP(4) FIND_STEP(3) FIND_STEP(2) FIND_STEP(1) FIND_STEP(0)
    const uint at = pos + 1u;
    return at < P8 && index_at(which, base + at) == target ? value_at(which, base + at) : 0.0;
}

// A detail's place: level (2^level squares per side), square (x, y), type
// 0 = horizontal (sign by column half), 1 = vertical (by row half), 2 = diagonal.
struct Place { uint level; uint x; uint y; uint kind; };

Place place_of(uint i) {
    const uint row = i / NMAP, col = i % NMAP;
    const uint level = findMSB(max(row, col));
    const uint s = 1u << level;
    Place q;
    q.level = level;
    q.kind = row < s ? 0u : (col < s ? 1u : 2u);
    q.x = q.kind == 1u ? col : col - s;
    q.y = q.kind == 0u ? row : row - s;
    return q;
}

uint index_of(uint level, uint x, uint y, uint kind) {
    const uint s = 1u << level;
    return (kind == 0u ? y : y + s) * NMAP + (kind == 1u ? x : x + s);
}

// Sign of a level-`coarse` wavelet of type `kind` over the quadrant holding
// the finer square (x, y) of level `level`.
float quadrant_sign(uint kind, uint level, uint x, uint y, uint coarse) {
    const uint shift = level - coarse - 1u;
    const uint qx = (x >> shift) & 1u, qy = (y >> shift) & 1u;
    const bool plus = kind == 0u ? qx == 0u : (kind == 1u ? qy == 0u : qx == qy);
    return plus ? 1.0 : -1.0;
}

float light_coeff(uint i, uint c) { return uintBitsToFloat(texelFetch(l, int(i))[c]); }
float light_square(Place q, uint c) {
    const uint at = NMAP * NMAP + ((1u << (2u * q.level)) - 1u) / 3u + q.y * (1u << q.level) + q.x;
    return uintBitsToFloat(texelFetch(l, int(at))[c]);
}

// A pixel list's value over the square of q: its scaling s0 plus its kept
// coarser details whose squares contain q's, ±2^coarse.
// Written out over the at most 6 coarser levels of a 128 x 128 map (NMAP <=
// 128) and the 3 types.
#define SQUARE_TERM(coarse, kind)                                                          \
    {                                                                                      \
        const uint shift = q.level - (coarse);                                             \
        const float v = find(which, base, index_of(coarse, q.x >> shift, q.y >> shift, kind)); \
        if (v != 0.0) s += v * float(1u << (coarse)) * quadrant_sign(kind, q.level, q.x, q.y, coarse); \
    }
#define SQUARE_LEVEL(coarse) \
    if ((coarse) < q.level) { SQUARE_TERM(coarse, 0u) SQUARE_TERM(coarse, 1u) SQUARE_TERM(coarse, 2u) }
float square_value(uint which, uint base, float s0, Place q) {
    float s = s0;
    SQUARE_LEVEL(0u) SQUARE_LEVEL(1u) SQUARE_LEVEL(2u) SQUARE_LEVEL(3u) SQUARE_LEVEL(4u) SQUARE_LEVEL(5u)
    return s;
}

void main() {
    const uint i = gl_GlobalInvocationID.x;
    if (i >= p.n) return;
    afp rgb[3];
    [[unroll]] for (uint c = 0; c < 3; c++) {
        const uint base = (3 * i + c) * P8; // slot 0 of the channel, in both lists
        const float v0 = value_at(VIS, base), b0 = value_at(BRDF, base);
        float total = light_coeff(0u, c) * v0 * b0;
        for (uint j = 1u; j < P8; j++) {
            const uint iv = index_at(VIS, base + j);
            if (iv == PAD) break;
            const float vj = value_at(VIS, base + j);
            const Place q = place_of(iv);
            // V and B equal: times the light's value over the square.
            const float bj = find(BRDF, base, iv);
            if (bj != 0.0) total += vj * bj * light_square(q, c);
            // The three types on q's square: B takes one of the two others,
            // the light the last.
            const float w = float(1u << q.level);
            const uint kb0 = q.kind == 0u ? 1u : 0u, kb1 = q.kind == 2u ? 1u : 2u;
            const float bk0 = find(BRDF, base, index_of(q.level, q.x, q.y, kb0));
            if (bk0 != 0.0) total += w * vj * bk0 * light_coeff(index_of(q.level, q.x, q.y, kb1), c);
            const float bk1 = find(BRDF, base, index_of(q.level, q.x, q.y, kb1));
            if (bk1 != 0.0) total += w * vj * bk1 * light_coeff(index_of(q.level, q.x, q.y, kb0), c);
            // The light and V equal: times B's value over the square.
            const float lv = light_coeff(iv, c);
            if (lv != 0.0) total += lv * vj * square_value(BRDF, base, b0, q);
        }
        // The light and B equal: times V's value over the square.
        for (uint k = 1u; k < P8; k++) {
            const uint ib = index_at(BRDF, base + k);
            if (ib == PAD) break;
            const float lb = light_coeff(ib, c);
            if (lb != 0.0) total += lb * value_at(BRDF, base + k) * square_value(VIS, base, v0, place_of(ib));
        }
        rgb[c] = afp(total * 0.28209479177387814); // 1 / sqrt(4 pi)
    }
    store_rgb(i, afpvec4(rgb[0], rgb[1], rgb[2], afp(0)));
    if (saturated != 0) atomicAdd(stats.saturated, saturated);
}
