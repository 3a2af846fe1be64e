#version 450
// The primary rays of a pinhole camera, generated and traced on the device:
// one pixel per invocation, its ray through the pixel's centre (the same
// arithmetic as Camera::ray on the host), the closest hit against the BVH of
// the surface points' mesh. hits[i] = (t, triangle, u, v) with the triangle
// index as bits, ~0u where the ray misses: the layout of bvh_trace_closest,
// what the interpolation kernel reads. Nothing comes from the host per frame
// but the push constants.
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_samplerless_texture_functions : require
#include "bvh.glsl"

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint STACK = 64; // >= the BVH's depth

layout(binding = 0) writeonly buffer Hits { vec4 hits[]; };
layout(binding = 1) uniform utextureBuffer nodes;
layout(binding = 2) uniform utextureBuffer tris;

// eye; forward; right scaled by tan(fov/2)·aspect; up scaled by tan(fov/2);
// the image's width and height, the first pixel of this dispatch, its count.
layout(push_constant) uniform P {
    vec4 eye;
    vec4 fwd;
    vec4 right;
    vec4 up;
    uint width;
    uint height;
    uint first;
    uint n;
} p;

uint stack[STACK];
#include "bvh_traverse.glsl"

void main() {
    const uint k = gl_GlobalInvocationID.x;
    if (k >= p.n) return;
    const uint i = p.first + k;
    const uint x = i % p.width, y = i / p.width;
    const float sx = 2.0 * (float(x) + 0.5) / float(p.width) - 1.0;
    const float sy = 1.0 - 2.0 * (float(y) + 0.5) / float(p.height);
    const vec3 dir = normalize(p.fwd.xyz + sx * p.right.xyz + sy * p.up.xyz);
    const PreparedRay r = prepare_ray(p.eye.xyz, dir);
    float tmax = 1.0 / 0.0;
    vec2 uv;
    const uint best = bvh_trace(r, 0.0, tmax, uv, false);
    hits[k] = vec4(tmax, uintBitsToFloat(best), uv);
}
