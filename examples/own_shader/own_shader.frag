#version 450
// The engine's deferred lighting as the fragment shader of a full-screen
// pass in a render pass: each fragment reads its pixel's G-buffer texel and
// shades it with nbf's network into the colour attachment.
#extension GL_GOOGLE_include_directive : require
#include "gbuffer.glsl"

layout(location = 0) out vec4 colour;

void main() {
    colour = shade_pixel(ivec2(gl_FragCoord.xy));
}
