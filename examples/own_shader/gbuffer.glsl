// The engine's side of the example pass, shared by its compute and its
// fragment shader: the G-buffer, the latents, and how nbf_shade's input
// comes out of them. An engine writes this part itself.
//
// set 0, binding 0  the G-buffer: per pixel the row of its latents, or
//                   0xffffffff where the pixel sees nothing (r32ui image)
// set 0, binding 1  the latents: rows of NBF_W0 halves, packed two per uint
//                   (one transport latent for DPI; visibility then BRDF for TPI)
// set 0, binding 2..4  nbf's weights, biases and light term (nbf_shade.glsl)
// push constants    the light's scale per channel, the background colour

#ifndef NBF_BINDING
#define NBF_BINDING 2
#endif
// The engine's own specialization constants would come first; nbf's start at 8.
#define NBF_CONSTANT_ID 8
#include "nbf_shade.glsl"

layout(set = 0, binding = 0, r32ui) uniform readonly uimage2D gbuffer;
layout(set = 0, binding = 1) readonly buffer Latents { uint halves[]; } latents;
layout(push_constant) uniform Frame {
    vec4 light_scale;
    vec4 background;
} frame;

// Input k of the pixel whose latent row is `item`.
float nbf_input(uint item, uint k) {
    const uint e = item * NBF_W0 + k;
    return unpackHalf2x16(latents.halves[e / 2])[e % 2];
}

// The pixel's colour: the network under the frame's light, in the light's units.
vec4 shade_pixel(ivec2 px) {
    const uint row = imageLoad(gbuffer, px).x;
    if (row == 0xffffffffu) return frame.background;
    return vec4(nbf_shade(row) * frame.light_scale.rgb, 1);
}
