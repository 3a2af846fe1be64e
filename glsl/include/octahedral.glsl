// Clarberg's equal-area octahedral mapping, square [0,1]^2 -> unit sphere
// (docs/architecture.md, "The sphere"; the same arithmetic as sphere::octahedral::square_to_sphere).
vec3 square_to_sphere(vec2 p) {
    const float u = 2.0 * p.x - 1.0, v = 2.0 * p.y - 1.0;
    const float up = abs(u), vp = abs(v);
    const float sd = 1.0 - (up + vp);
    const float r = 1.0 - abs(sd);
    const float phi = (r == 0.0 ? 1.0 : (vp - up) / r + 1.0) * 0.78539816339744831;
    const float z = sd < 0.0 ? -(1.0 - r * r) : (1.0 - r * r);
    const float k = r * sqrt(max(2.0 - r * r, 0.0));
    return vec3((u < 0.0 ? -cos(phi) : cos(phi)) * k, (v < 0.0 ? -sin(phi) : sin(phi)) * k, z);
}

// Direction of the centre of texel (ix, iy) of an n x n map.
vec3 texel_direction(uint ix, uint iy, uint n) {
    return square_to_sphere((vec2(ix, iy) + 0.5) / float(n));
}
