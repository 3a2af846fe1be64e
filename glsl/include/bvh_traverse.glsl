// Stack-based traversal of nbf's BVH2 (layout in bvh.glsl). Needs, before
// inclusion: `uniform utextureBuffer nodes, tris` and `uint stack[STACK]`
// with STACK at least the BVH's depth (then it cannot overflow).
//
// Returns the original index of the nearest triangle hit in (tmin, tmax)
// and shrinks tmax to its distance (uv: barycentrics of v1, v2), or ~0u.
// With any_hit (a constant at every call site) it returns the first hit
// found instead (shadow / visibility rays: early exit).
uint bvh_trace(PreparedRay r, float tmin, inout float tmax, out vec2 uv, const bool any_hit) {
    uint best = ~0u;
    uv = vec2(0.0);
    uint sp = 0;
    uint node = 0;
    if (ray_box(r, uintBitsToFloat(texelFetch(nodes, 0).xyz), uintBitsToFloat(texelFetch(nodes, 1).xyz), tmin, tmax) < 0.0)
        return best;
    while (true) {
        const uvec4 n0 = texelFetch(nodes, int(2 * node));
        const uvec4 n1 = texelFetch(nodes, int(2 * node + 1));
        const uint first = n0.w, count = n1.w;
        if (count > 0) {
            for (uint k = first; k < first + count; k++) {
                const uvec4 t0 = texelFetch(tris, int(3 * k));
                const uvec4 t1 = texelFetch(tris, int(3 * k + 1));
                const uvec4 t2 = texelFetch(tris, int(3 * k + 2));
                vec3 tuv;
                if (ray_triangle(r, uintBitsToFloat(t0.xyz), uintBitsToFloat(t1.xyz), uintBitsToFloat(t2.xyz), tmin, tmax, tuv)) {
                    tmax = tuv.x;
                    best = t0.w;
                    uv = tuv.yz;
                    if (any_hit) return best;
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
                continue;
            }
            if (h0 >= 0.0 || h1 >= 0.0) {
                node = h0 >= 0.0 ? c0 : c1;
                continue;
            }
        }
        if (sp == 0) break;
        node = stack[--sp];
    }
    return best;
}
