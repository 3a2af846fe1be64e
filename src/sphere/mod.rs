//! Spherical functions: the equal-area octahedral map, environment maps,
//! rotations, skies, and the built-in light.

pub mod envmap;
pub mod octahedral;
pub mod rotation;
pub mod sky;

use glam::Vec3;

use octahedral::SphericalMap;

/// The built-in light: a sky gradient (z up) and a 2.5° sun at 35°
/// elevation, which holds about half of the light — an all-frequency light
/// (sharp shadows) that needs no file.
pub fn builtin_sky(n: usize) -> SphericalMap {
    let (el, az) = (35f32.to_radians(), 40f32.to_radians());
    let sun = Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
    let cos_r = 2.5f32.to_radians().cos();
    // Sun radiance: ~the sky's power over the disc's ~6e-3 sr.
    let sun_l = [900.0, 820.0, 700.0];
    SphericalMap::from_fn(n, 4, |d| {
        let d = Vec3::from(d);
        let up = d.z;
        let mut c = if up >= 0.0 {
            let t = up.sqrt();
            [
                0.9 - 0.6 * t + 0.1,
                0.95 - 0.45 * t + 0.1,
                1.0 - 0.1 * t + 0.1,
            ]
        } else {
            // Dim ground bounce below the horizon.
            [0.12, 0.1, 0.08]
        };
        if d.dot(sun) >= cos_r {
            for k in 0..3 {
                c[k] += sun_l[k];
            }
        }
        c
    })
}
