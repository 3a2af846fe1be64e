#version 450
// Ray-query-free BVH traversal, one ray per invocation: a stack-based walk of
// nbf's BVH2 (layout in include/bvh.glsl), children visited near-first, and
// the watertight ray-triangle test.
//
// Variants (one source):
//   NBF_CLOSEST  closest hit: hits[i] = (t, triangle, u, v) with the original
//                triangle index as bits, ~0u where the ray misses (t = tmax)
//   NBF_ANY      any hit with early exit (shadow / visibility rays):
//                hit[i] = 1 if anything lies in (tmin, tmax), else 0
//
// The stack is a private array sized by a specialization constant from the
// BVH's depth, so it cannot overflow. Nodes and triangles are read by texel
// fetch (on lavapipe a plain gather; an SSBO load at a lane-varying address
// is a loop over the lanes).
//
// rays [R][2] vec4: (origin, tmin), (direction, tmax); direction need not be unit.
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#include "bvh.glsl"

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint STACK = 64; // >= the BVH's depth

layout(binding = 0) readonly buffer Rays { vec4 rays[]; };
#if defined(NBF_CLOSEST)
layout(binding = 1) writeonly buffer Hits { vec4 hits[]; };
#elif defined(NBF_ANY)
layout(binding = 1) writeonly buffer Hits { uint hit[]; };
#else
#error "define NBF_CLOSEST or NBF_ANY"
#endif
layout(binding = 2) uniform utextureBuffer nodes;
layout(binding = 3) uniform utextureBuffer tris;

layout(push_constant) uniform P { uint n; } p;

uint stack[STACK];
#include "bvh_traverse.glsl"

void main() {
    const uint i = gl_GlobalInvocationID.x;
    if (i >= p.n) return;
    const vec4 o = rays[2 * i], d = rays[2 * i + 1];
    const PreparedRay r = prepare_ray(o.xyz, d.xyz);
    float tmax = d.w;
    vec2 uv;
#if defined(NBF_CLOSEST)
    const uint best = bvh_trace(r, o.w, tmax, uv, false);
    hits[i] = vec4(tmax, uintBitsToFloat(best), uv);
#else
    hit[i] = bvh_trace(r, o.w, tmax, uv, true) != ~0u ? 1u : 0u;
#endif
}
