//! The subset of Burley's principled BRDF (2012) nbf shades, on the CPU: the
//! same arithmetic as `glsl/include/brdf.glsl` (the reference of the BRDF-slice maps).

use glam::Vec3;

use super::mesh::Material;

fn schlick_weight(c: f32) -> f32 {
    let m = (1.0 - c).clamp(0.0, 1.0);
    let m2 = m * m;
    m2 * m2 * m
}

fn smith_g1_ggx(ndv: f32, a: f32) -> f32 {
    let (a2, c2) = (a * a, ndv * ndv);
    2.0 * ndv / (ndv + (a2 + (1.0 - a2) * c2).sqrt())
}

/// f_r(l, v) for unit normal `n`, light direction `l` and view direction `v`
/// (both away from the surface); 0 below either horizon.
pub fn principled(n: Vec3, l: Vec3, v: Vec3, m: &Material) -> Vec3 {
    let (ndl, ndv) = (n.dot(l), n.dot(v));
    if ndl <= 0.0 || ndv <= 0.0 {
        return Vec3::ZERO;
    }
    let base = Vec3::from(m.base_color);
    let h = (l + v).normalize();
    let (ndh, ldh) = (n.dot(h).max(0.0), l.dot(h).max(0.0));
    let (fl, fv) = (schlick_weight(ndl), schlick_weight(ndv));
    let fd90 = 0.5 + 2.0 * ldh * ldh * m.roughness;
    let fd = (1.0 + (fd90 - 1.0) * fl) * (1.0 + (fd90 - 1.0) * fv);
    let a = (m.roughness * m.roughness).max(1e-3);
    let a2 = a * a;
    let t = ndh * ndh * (a2 - 1.0) + 1.0;
    let d = a2 / (std::f32::consts::PI * t * t);
    let f0 = Vec3::splat(0.08 * m.specular).lerp(base, m.metallic);
    let f = f0.lerp(Vec3::ONE, schlick_weight(ldh));
    let ag = (0.5 + 0.5 * m.roughness).powi(2);
    let g = smith_g1_ggx(ndl, ag) * smith_g1_ggx(ndv, ag);
    (1.0 - m.metallic) * base / std::f32::consts::PI * fd + d * f * g / (4.0 * ndl * ndv)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Energy: the directional albedo ∫ f_r cos dω of a rough dielectric is
    /// below 1 and near the base colour's diffuse albedo; the BRDF is
    /// reciprocal, and zero below the horizon.
    #[test]
    fn principled_brdf_is_sane() {
        let m = Material {
            base_color: [0.5, 0.5, 0.5],
            roughness: 0.7,
            metallic: 0.0,
            specular: 0.5,
        };
        let n = Vec3::Z;
        let v = Vec3::new(0.3, 0.0, 1.0).normalize();
        let map = crate::sphere::octahedral::SphericalMap::from_fn(128, 2, |w| {
            let l = Vec3::from(w);
            let f = principled(n, l, v, &m) * n.dot(l).max(0.0);
            [f.x, f.y, f.z]
        });
        let albedo = map.integral()[0];
        assert!((0.4..0.75).contains(&albedo), "{albedo}");
        let l = Vec3::new(-0.5, 0.4, 0.7).normalize();
        let (a, b) = (principled(n, l, v, &m), principled(n, v, l, &m));
        assert!((a - b).abs().max_element() < 1e-5 * a.max_element());
        assert_eq!(principled(n, -l, v, &m), Vec3::ZERO);
    }
}
