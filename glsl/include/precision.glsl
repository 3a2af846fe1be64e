// Precision macros shared by every kernel (after ncnn's sfp/afp/lfp scheme).
//
// One source, three variants, chosen by a macro the build script passes:
//   NBF_F16S  fp16 storage, fp32 arithmetic (default on lavapipe, where fp16
//             arithmetic is emulated and 2.5-3x slower than fp32)
//   NBF_F16A  fp16 storage, fp16 arithmetic (for GPUs with fast fp16 ALUs)
//   NBF_F32   fp32 storage, fp32 arithmetic (reference / devices without fp16)
//
// Storage is always read and written as packed 32-bit words in `uvec4` units
// (8 halves or 4 floats per load).  On lavapipe every load at a lane-varying
// address is a scalar loop over the 8 lanes, so the widest load wins; packed
// words also mean the fp16-storage variant needs no 16-bit-storage feature.
//
//   afp / afpvec4   arithmetic type (accumulators, activations)
//   lfp / lfpvec4   shared-memory type (weight tiles)
//   SFP_PER_UVEC4   storage elements per uvec4 word
#if defined(NBF_F16A)
#extension GL_EXT_shader_explicit_arithmetic_types_float16 : require
#define afp float16_t
#define afpvec4 f16vec4
#define lfp float16_t
#define lfpvec4 f16vec4
#define SFP_PER_UVEC4 8
#elif defined(NBF_F16S)
#define afp float
#define afpvec4 vec4
#define lfp float
#define lfpvec4 vec4
#define SFP_PER_UVEC4 8
#elif defined(NBF_F32)
#define afp float
#define afpvec4 vec4
#define lfp float
#define lfpvec4 vec4
#define SFP_PER_UVEC4 4
#else
#error "define one of NBF_F16S, NBF_F16A, NBF_F32"
#endif

// Unpack one storage word into SFP_PER_UVEC4 arithmetic values.
#if SFP_PER_UVEC4 == 8
#if defined(NBF_F16A)
afpvec4 sfp_lo(uvec4 w) { return afpvec4(unpackFloat2x16(w.x), unpackFloat2x16(w.y)); }
afpvec4 sfp_hi(uvec4 w) { return afpvec4(unpackFloat2x16(w.z), unpackFloat2x16(w.w)); }
uvec4 sfp_pack8(afpvec4 lo, afpvec4 hi) {
    return uvec4(packFloat2x16(lo.xy), packFloat2x16(lo.zw), packFloat2x16(hi.xy), packFloat2x16(hi.zw));
}
#else
afpvec4 sfp_lo(uvec4 w) { return afpvec4(unpackHalf2x16(w.x), unpackHalf2x16(w.y)); }
afpvec4 sfp_hi(uvec4 w) { return afpvec4(unpackHalf2x16(w.z), unpackHalf2x16(w.w)); }
uvec4 sfp_pack8(afpvec4 lo, afpvec4 hi) {
    return uvec4(packHalf2x16(lo.xy), packHalf2x16(lo.zw), packHalf2x16(hi.xy), packHalf2x16(hi.zw));
}
#endif
#else
afpvec4 sfp_4(uvec4 w) { return afpvec4(uintBitsToFloat(w)); }
uvec4 sfp_pack4(afpvec4 v) { return floatBitsToUint(vec4(v)); }
#endif

// Saturation before a store: values the storage type cannot hold (|v| above
// fp16's 65504, or Inf) are clamped to the largest finite value and NaN
// becomes 0, and each such value is counted in `n` (the kernel adds the count
// to its stats buffer, which the launcher reports). fp32 accumulation cannot
// overflow on finite fp16 inputs, fp16 accumulation can: this keeps Inf/NaN
// out of every buffer.
#if SFP_PER_UVEC4 == 8
#define SFP_MAX 65504.0
#else
#define SFP_MAX 3.4028234e38
#endif
afpvec4 sfp_saturate(afpvec4 v, inout uint n) {
    const bvec4 bad = not(lessThanEqual(abs(v), afpvec4(SFP_MAX))); // also true for NaN
    if (any(bad)) {
        n += uint(bad.x) + uint(bad.y) + uint(bad.z) + uint(bad.w);
        const afpvec4 c = mix(clamp(v, afpvec4(-SFP_MAX), afpvec4(SFP_MAX)), afpvec4(0), isnan(v));
        v = mix(v, c, bad);
    }
    return v;
}

// ncnn's "spec constant or push constant": a specialization constant of 0
// falls back to the push-constant value, so one pipeline serves any shape.
#define psc(sc, field) (sc == 0 ? p.field : sc)
