// nbf's GPU BVH layout and the two tests every traversal kernel needs.
//
// Layout (built by src/scene/bvh.rs from an obvhs Bvh2, root at node 0):
//   nodes  [M][2] texels: (min.xyz, first), (max.xyz, count), floats as bits.
//          count > 0: a leaf of triangles first..first+count-1;
//          count = 0: an inner node with children first and first+1.
//   tris   [T][3] texels: (v0.xyz, original triangle index), (v1.xyz,
//          material id), (v2.xyz, 0), in leaf order.

// A ray prepared for the watertight test of Woop, Benthin and Wald (JCGT
// 2013): its direction's largest axis becomes z (swapping x and y where that
// axis is negative keeps the winding), and the shear that makes the ray
// the +z axis.
struct PreparedRay {
    vec3 org;
    vec3 inv_dir;
    uint kz;   // largest axis of |dir|
    bool swap; // dir[kz] < 0
    vec3 shear; // (Sx, Sy, Sz)
};

vec3 ray_permute(PreparedRay r, vec3 v) {
    const vec3 p = r.kz == 0u ? v.yzx : (r.kz == 1u ? v.zxy : v.xyz);
    return r.swap ? p.yxz : p;
}

// 1/d with zero components replaced by a huge value of the same sign, so
// slab distances are never NaN.
float safe_inverse(float d) {
    return abs(d) < 1e-30 ? (d < 0.0 ? -1e30 : 1e30) : 1.0 / d;
}

PreparedRay prepare_ray(vec3 org, vec3 dir) {
    PreparedRay r;
    r.org = org;
    r.inv_dir = vec3(safe_inverse(dir.x), safe_inverse(dir.y), safe_inverse(dir.z));
    const vec3 a = abs(dir);
    r.kz = a.x >= a.y ? (a.x >= a.z ? 0u : 2u) : (a.y >= a.z ? 1u : 2u);
    r.swap = dir[r.kz] < 0.0;
    const vec3 d = ray_permute(r, dir);
    r.shear = vec3(d.x / d.z, d.y / d.z, 1.0 / d.z);
    return r;
}

// Slab test of a box against (tmin, tmax); returns the entry distance or -1
// on a miss. The exit distance is scaled by 1 + 2 gamma(3) (Ize 2013) so that
// rounding never culls a box the ray touches.
float ray_box(PreparedRay r, vec3 lo, vec3 hi, float tmin, float tmax) {
    const vec3 t0 = (lo - r.org) * r.inv_dir;
    const vec3 t1 = (hi - r.org) * r.inv_dir;
    const vec3 tn = min(t0, t1), tf = max(t0, t1);
    const float tnear = max(max(tn.x, tn.y), max(tn.z, tmin));
    const float tfar = min(min(tf.x, tf.y), min(tf.z, tmax)) * 1.00000024;
    return tnear <= tfar ? tnear : -1.0;
}

// Watertight ray-triangle test: true and (t, u, v) (the barycentric weights
// of v1 and v2) when the ray hits the triangle at tmin < t < tmax. Edges and
// vertices shared by two triangles are hit by exactly one of them or both,
// never neither (no cracks).
bool ray_triangle(PreparedRay r, vec3 v0, vec3 v1, vec3 v2, float tmin, float tmax, out vec3 tuv) {
    const vec3 a = ray_permute(r, v0 - r.org);
    const vec3 b = ray_permute(r, v1 - r.org);
    const vec3 c = ray_permute(r, v2 - r.org);
    const float ax = a.x - r.shear.x * a.z, ay = a.y - r.shear.y * a.z;
    const float bx = b.x - r.shear.x * b.z, by = b.y - r.shear.y * b.z;
    const float cx = c.x - r.shear.x * c.z, cy = c.y - r.shear.y * c.z;
    const float u = cx * by - cy * bx;
    const float v = ax * cy - ay * cx;
    const float w = bx * ay - by * ax;
    if ((u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0)) return false;
    const float det = u + v + w;
    if (det == 0.0) return false;
    const float t = (u * r.shear.z * a.z + v * r.shear.z * b.z + w * r.shear.z * c.z) / det;
    if (!(t > tmin && t < tmax)) return false;
    tuv = vec3(t, v / det, w / det);
    return true;
}
