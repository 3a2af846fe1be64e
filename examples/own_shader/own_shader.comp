#version 450
// The engine's deferred lighting as a compute pass: one invocation per
// pixel reads the G-buffer and shades it with nbf's network.
#extension GL_GOOGLE_include_directive : require
#include "gbuffer.glsl"

layout(local_size_x = 8, local_size_y = 8) in;
layout(set = 0, binding = 5, rgba32f) uniform writeonly image2D shaded;

void main() {
    const ivec2 px = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(px, imageSize(gbuffer)))) return;
    imageStore(shaded, px, shade_pixel(px));
}
