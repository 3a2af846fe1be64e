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

void main() {
    const uint i = gl_GlobalInvocationID.x;
    if (i >= p.n) return;
    const vec4 o = rays[2 * i], d = rays[2 * i + 1];
    const PreparedRay r = prepare_ray(o.xyz, d.xyz);
    const float tmin = o.w;
    float tmax = d.w;
    uint best = ~0u;
    vec2 best_uv = vec2(0.0);
    uint sp = 0;
    uint node = 0;
    bool done = ray_box(r, uintBitsToFloat(texelFetch(nodes, 0).xyz),
                        uintBitsToFloat(texelFetch(nodes, 1).xyz), tmin, tmax) < 0.0;
    while (!done) {
        const uvec4 n0 = texelFetch(nodes, int(2 * node));
        const uvec4 n1 = texelFetch(nodes, int(2 * node + 1));
        const uint first = n0.w, count = n1.w;
        bool pop = true;
        if (count > 0) {
            for (uint k = first; k < first + count; k++) {
                const uvec4 t0 = texelFetch(tris, int(3 * k));
                const uvec4 t1 = texelFetch(tris, int(3 * k + 1));
                const uvec4 t2 = texelFetch(tris, int(3 * k + 2));
                vec3 tuv;
                if (ray_triangle(r, uintBitsToFloat(t0.xyz), uintBitsToFloat(t1.xyz),
                                 uintBitsToFloat(t2.xyz), tmin, tmax, tuv)) {
                    tmax = tuv.x;
                    best = t0.w;
                    best_uv = tuv.yz;
#if defined(NBF_ANY)
                    done = true;
                    break;
#endif
                }
            }
        } else {
            const uint c0 = first, c1 = first + 1;
            const float h0 = ray_box(r, uintBitsToFloat(texelFetch(nodes, int(2 * c0)).xyz),
                                     uintBitsToFloat(texelFetch(nodes, int(2 * c0 + 1)).xyz), tmin, tmax);
            const float h1 = ray_box(r, uintBitsToFloat(texelFetch(nodes, int(2 * c1)).xyz),
                                     uintBitsToFloat(texelFetch(nodes, int(2 * c1 + 1)).xyz), tmin, tmax);
            if (h0 >= 0.0 && h1 >= 0.0) {
                stack[sp++] = h0 <= h1 ? c1 : c0; // the far child waits
                node = h0 <= h1 ? c0 : c1;
                pop = false;
            } else if (h0 >= 0.0 || h1 >= 0.0) {
                node = h0 >= 0.0 ? c0 : c1;
                pop = false;
            }
        }
        if (pop && !done) {
            if (sp == 0) break;
            node = stack[--sp];
        }
    }
#if defined(NBF_CLOSEST)
    hits[i] = vec4(tmax, uintBitsToFloat(best), best_uv);
#else
    hit[i] = best != ~0u ? 1u : 0u;
#endif
}
