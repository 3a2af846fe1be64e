// nbf_shade.glsl: nbf's DPI or TPI network inside an engine's own shader
// (compute, fragment or any other stage). Public interface of the nbf crate:
// `nbf::shade::INCLUDE_DIR` is this folder, `nbf::shade::NBF_SHADE_GLSL` this
// text; `nbf::shade::ShaderNet` uploads the weights in the layout below and
// computes the light term on the device.
//
// What the engine defines before `#include "nbf_shade.glsl"`:
//   NBF_F16S or NBF_F32   the precision of the uploaded weights
//                         (ShaderNet::precision; NBF_F16A: fp16 arithmetic too,
//                         needs GL_EXT_shader_explicit_arithmetic_types_float16)
//   NBF_SET               descriptor set of nbf's bindings (default 0)
//   NBF_BINDING           its first binding (default 0); nbf takes three:
//                           NBF_BINDING + 0  nbf_w, the weights     readonly buffer of uvec4
//                           NBF_BINDING + 1  nbf_b, the biases      readonly buffer of uvec4
//                           NBF_BINDING + 2  nbf_c, the light term  readonly buffer of vec4 (fp32)
//                         (storage buffers; the names are what ShaderNet::check_module
//                         looks for, so keep the module's debug names)
//   NBF_WEIGHTS_TEXEL     (optional) the weights as a uniform texel buffer
//                         (utextureBuffer, R32G32B32A32_UINT view) rather than
//                         a storage buffer: faster on CPU devices; the Rust
//                         side's ShaderInterface::texel_weights says the same
//   NBF_CONSTANT_ID       its first specialization constant id (default 0);
//                         nbf takes twelve, NBF_CONSTANT_ID + 0 .. + 11:
//                           +0 layers, +1..+6 widths (per-item input, hidden..., output),
//                           +7 hidden and +8 output activation, +9 widest hidden
//                           layer (a multiple of 16), +10 LeakyReLU slope (float);
//                           +11 the storage precision this file was compiled for
//                           (16 or 32): not set by the engine, nbf's
//                           `ShaderNet::check_module` reads it off the SPIR-V and
//                           refuses weights of the other precision.
// and the function that gives the network its per-item input (the prototype
// is below; the engine writes the body, reading its own buffers):
//   float nbf_input(uint item, uint k);
//     DPI: k < 192, the transport latent of `item` (a pixel, a surface point
//          or a barycentric blend of three: whatever the engine's item is);
//     TPI: k < 192 the visibility latent, 192 <= k < 384 the BRDF latent.
//
// What it gives:
//   vec3 nbf_shade(uint item);
//     the network's RGB for `item` under the frame's light, in units of the
//     normalised light: multiply by LightPath::scale (per channel; also
//     NeuralShading::light_scale, BakedScene::light_scale).
//
// Layouts (elements of the storage precision, packed 8 halves or 4 floats
// per uvec4; the same as glsl/mlp_fused.comp's):
//   weights  layer after layer; layer l = ceil(W_{l+1} / 16) blocks, each
//            W_l^T [K8_l][16] (K8_l: W_l rounded up to a multiple of 8),
//            zero padded. Layer 0 holds the per-item columns only: the
//            light's columns are folded into the light term.
//   biases   of layers 1.., each padded to a multiple of 16
//   light term  W1 floats: c = W_light z_light + b0, written by
//            ShaderNet::record_light_term from the LightPath's live row,
//            once per frame (or light change)
//
// Arithmetic: one item per call, fp32 sums (fp16 with NBF_F16A), inputs and
// hidden activations rounded to the storage precision between layers, as
// nbf's own fused kernel does; results therefore match it within that
// kernel's declared tolerance.

#ifndef NBF_SHADE_GLSL
#define NBF_SHADE_GLSL

#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_control_flow_attributes : require
#if defined(NBF_WEIGHTS_TEXEL)
#extension GL_EXT_samplerless_texture_functions : require
#endif

#ifndef NBF_SET
#define NBF_SET 0
#endif
#ifndef NBF_BINDING
#define NBF_BINDING 0
#endif
#ifndef NBF_CONSTANT_ID
#define NBF_CONSTANT_ID 0
#endif

#include "precision.glsl"
#include "activation.glsl"

#if SFP_PER_UVEC4 == 8
#define NBF_STORAGE_BITS 16
#else
#define NBF_STORAGE_BITS 32
#endif

layout(constant_id = NBF_CONSTANT_ID + 0) const uint NBF_NL = 1;
layout(constant_id = NBF_CONSTANT_ID + 1) const uint NBF_W0 = 8;
layout(constant_id = NBF_CONSTANT_ID + 2) const uint NBF_W1 = 8;
layout(constant_id = NBF_CONSTANT_ID + 3) const uint NBF_W2 = 8;
layout(constant_id = NBF_CONSTANT_ID + 4) const uint NBF_W3 = 8;
layout(constant_id = NBF_CONSTANT_ID + 5) const uint NBF_W4 = 8;
layout(constant_id = NBF_CONSTANT_ID + 6) const uint NBF_W5 = 8;
layout(constant_id = NBF_CONSTANT_ID + 7) const uint NBF_ACT_H = ACT_LEAKY;
layout(constant_id = NBF_CONSTANT_ID + 8) const uint NBF_ACT_O = ACT_NONE;
layout(constant_id = NBF_CONSTANT_ID + 9) const uint NBF_HMAX = 16;
layout(constant_id = NBF_CONSTANT_ID + 10) const float NBF_SLOPE = 0.01;
layout(constant_id = NBF_CONSTANT_ID + 11) const uint NBF_STORAGE = NBF_STORAGE_BITS;

#if defined(NBF_WEIGHTS_TEXEL)
// The weights as a texel buffer (R32G32B32A32_UINT view, ShaderNet::weights_view):
// on CPU devices (lavapipe) a texel fetch is one gather where a storage
// buffer load is a loop over the lanes.
layout(set = NBF_SET, binding = NBF_BINDING + 0) uniform utextureBuffer nbf_w;
#define NBF_WLOAD(i) texelFetch(nbf_w, int(i))
#else
layout(set = NBF_SET, binding = NBF_BINDING + 0) readonly buffer NbfWeights { uvec4 v[]; } nbf_w;
#define NBF_WLOAD(i) nbf_w.v[i]
#endif
layout(set = NBF_SET, binding = NBF_BINDING + 1) readonly buffer NbfBiases { uvec4 v[]; } nbf_b;
layout(set = NBF_SET, binding = NBF_BINDING + 2) readonly buffer NbfLightTerm { vec4 v[]; } nbf_c;

float nbf_input(uint item, uint k);

#define NBF_MT 16
#define NBF_WPK (NBF_MT / SFP_PER_UVEC4)

uint nbf_width(uint l) {
    return l == 0 ? NBF_W0 : l == 1 ? NBF_W1 : l == 2 ? NBF_W2 : l == 3 ? NBF_W3 : l == 4 ? NBF_W4 : NBF_W5;
}
uint nbf_k8(uint l) { return (nbf_width(l) + 7) / 8 * 8; }
uint nbf_mp(uint l) { return (nbf_width(l + 1) + NBF_MT - 1) / NBF_MT * NBF_MT; }
uint nbf_woff(uint l) {
    uint o = 0;
    for (uint j = 0; j < l; j++) o += nbf_k8(j) * nbf_mp(j) / SFP_PER_UVEC4;
    return o;
}
uint nbf_boff(uint l) {
    uint o = 0;
    for (uint j = 1; j < l; j++) o += nbf_mp(j);
    return o;
}

// The hidden activations of the current item, two layers' worth, in the
// storage format (so that they round as nbf's kernel rounds them).
uvec4 nbf_ha[NBF_HMAX / SFP_PER_UVEC4];
uvec4 nbf_hb[NBF_HMAX / SFP_PER_UVEC4];
afpvec4 nbf_acc[NBF_MT / 4];

// One value rounded to the storage precision.
afp nbf_stored(float v) {
#if SFP_PER_UVEC4 == 8
    return afp(unpackHalf2x16(packHalf2x16(vec2(v, 0))).x);
#else
    return afp(v);
#endif
}

// acc += block `blk` of layer l's weights times 8 inputs from kk.
void nbf_fma8(uint l, uint blk, uint kk, afp xv[8]) {
    const uint wi0 = nbf_woff(l) + (blk * nbf_k8(l) + kk) * NBF_WPK;
    [[unroll]] for (uint j = 0; j < 8; j++) {
        [[unroll]] for (uint cw = 0; cw < NBF_WPK; cw++) {
            const uvec4 word = NBF_WLOAD(wi0 + j * NBF_WPK + cw);
#if SFP_PER_UVEC4 == 8
            nbf_acc[2 * cw] += xv[j] * sfp_lo(word);
            nbf_acc[2 * cw + 1] += xv[j] * sfp_hi(word);
#else
            nbf_acc[cw] += xv[j] * sfp_4(word);
#endif
        }
    }
}

afpvec4 nbf_bias4(uint l, uint m) {
    if (l == 0) return m < NBF_W1 ? afpvec4(nbf_c.v[m / 4]) : afpvec4(0);
    const uint e = nbf_boff(l) + m;
#if SFP_PER_UVEC4 == 8
    const uvec4 bw = nbf_b.v[e / 8];
    return (e % 8 == 0) ? sfp_lo(bw) : sfp_hi(bw);
#else
    return sfp_4(nbf_b.v[e / 4]);
#endif
}

// Block `blk` of layer l finished: bias, activation, saturation to the
// storage range (as nbf's kernels store), then packed for the next layer.
void nbf_finish(uint l, uint blk, out afpvec4 o[NBF_MT / 4]) {
    const uint act = l == NBF_NL - 1 ? NBF_ACT_O : NBF_ACT_H;
    uint saturated = 0;
    [[unroll]] for (uint q = 0; q < NBF_MT / 4; q++)
        o[q] = sfp_saturate(activate(nbf_acc[q] + nbf_bias4(l, blk * NBF_MT + q * 4), act, NBF_SLOPE), saturated);
}

void nbf_clear() {
    [[unroll]] for (uint q = 0; q < NBF_MT / 4; q++) nbf_acc[q] = afpvec4(0);
}

#if SFP_PER_UVEC4 == 8
#define NBF_STORE(DST, blk, o) \
    [[unroll]] for (uint cw = 0; cw < NBF_MT / 8; cw++) DST[(blk) * (NBF_MT / 8) + cw] = sfp_pack8(o[2 * cw], o[2 * cw + 1]);
#define NBF_LOAD(SRC, kk, lo, hi) \
    const uvec4 t_ = SRC[(kk) / 8];  \
    const afpvec4 lo = sfp_lo(t_), hi = sfp_hi(t_);
#else
#define NBF_STORE(DST, blk, o) \
    [[unroll]] for (uint cw = 0; cw < NBF_MT / 4; cw++) DST[(blk) * (NBF_MT / 4) + cw] = sfp_pack4(o[cw]);
#define NBF_LOAD(SRC, kk, lo, hi) \
    const afpvec4 lo = sfp_4(SRC[(kk) / 4]), hi = sfp_4(SRC[(kk) / 4 + 1]);
#endif

// The output block holding columns 0..2 is block 0 (the RGB).
vec3 nbf_out;

#define NBF_END_BLOCK(DST, l, blk)                       \
    {                                                    \
        afpvec4 o[NBF_MT / 4];                           \
        nbf_finish(l, blk, o);                           \
        if ((l) == NBF_NL - 1) {                         \
            if ((blk) == 0) nbf_out = vec3(nbf_stored_v(o[0])); \
        } else {                                         \
            NBF_STORE(DST, blk, o)                       \
        }                                                \
    }

// The first three outputs rounded to storage, as nbf's kernel writes them.
vec4 nbf_stored_v(afpvec4 v) {
    return vec4(nbf_stored(float(v.x)), nbf_stored(float(v.y)), nbf_stored(float(v.z)), nbf_stored(float(v.w)));
}

void nbf_layer_first(uint item) {
    for (uint blk = 0; blk < nbf_mp(0) / NBF_MT; blk++) {
        nbf_clear();
        for (uint kk = 0; kk < nbf_k8(0); kk += 8) {
            afp xv[8];
            [[unroll]] for (uint j = 0; j < 8; j++)
                xv[j] = kk + j < NBF_W0 ? nbf_stored(nbf_input(item, kk + j)) : afp(0);
            nbf_fma8(0, blk, kk, xv);
        }
        NBF_END_BLOCK(nbf_ha, 0, blk)
    }
}

#define NBF_LAYER(SRC, DST, l)                                                  \
    for (uint blk = 0; blk < nbf_mp(l) / NBF_MT; blk++) {                       \
        nbf_clear();                                                            \
        for (uint kk = 0; kk < nbf_k8(l); kk += 8) {                            \
            NBF_LOAD(SRC, kk, lo, hi)                                           \
            afp xv[8] = afp[8](lo.x, lo.y, lo.z, lo.w, hi.x, hi.y, hi.z, hi.w); \
            nbf_fma8(l, blk, kk, xv);                                           \
        }                                                                       \
        NBF_END_BLOCK(DST, l, blk)                                              \
    }

vec3 nbf_shade(uint item) {
    nbf_layer_first(item);
    if (NBF_NL > 1) { NBF_LAYER(nbf_ha, nbf_hb, 1) }
    if (NBF_NL > 2) { NBF_LAYER(nbf_hb, nbf_ha, 2) }
    if (NBF_NL > 3) { NBF_LAYER(nbf_ha, nbf_hb, 3) }
    if (NBF_NL > 4) { NBF_LAYER(nbf_hb, nbf_ha, 4) }
    return nbf_out;
}

#endif // NBF_SHADE_GLSL
