//! A clear daylight sky by the Preetham, Shirley and Smits model (1999):
//! the Perez distribution of luminance and chromaticity over the sky for a
//! turbidity T and a sun position, the sun's disc attenuated by the same
//! atmosphere (Rayleigh and Ångström aerosol extinction along the air mass
//! of Kasten and Young), and a diffuse ground lit by both. Sky and sun come
//! from one turbidity and one sun direction, so they are consistent: a low
//! sun is dim and red, its sky bright near the horizon around it.
//!
//! Units: the sky's radiance in cd/m² (the model's kcd/m² × 1000), the sun's
//! in the same units so that its disc integrates to its illuminance at
//! normal incidence (128 klx outside the atmosphere, times the
//! transmittance), RGB as linear sRGB of CIE XYZ. Only ratios matter to the
//! networks (their lights are normalised); the ratio of sun to sky is the
//! model's (about 5–10 : 1 in illuminance for a clear midday sky).

use glam::Vec3;

use super::octahedral::{SphericalMap, texel_solid_angle};

/// One sky: turbidity, where the sun is, how large its disc is drawn, and
/// the ground's albedo.
#[derive(Clone, Copy, Debug)]
pub struct Sky {
    /// Haze: 2 (very clear) to about 10 (hazy).
    pub turbidity: f32,
    /// The zenith (unit).
    pub up: Vec3,
    /// Towards the sun (unit), on the up side of the horizon.
    pub sun: Vec3,
    /// The sun's drawn angular radius in radians (the real 0.27° is below a
    /// texel at 128²; the disc keeps the sun's energy at any radius).
    pub sun_radius: f32,
    /// Lambertian albedo of the ground below the horizon, per channel.
    pub ground_albedo: [f32; 3],
}

/// Solar illuminance outside the atmosphere, lux.
const SOLAR_LUX: f32 = 128_000.0;

/// Perez coefficients (A..E) of luminance Y and chromaticities x, y at
/// turbidity `t` (Preetham et al., Appendix A.2).
fn perez_coefficients(t: f32) -> [[f32; 5]; 3] {
    [
        [
            0.1787 * t - 1.4630,
            -0.3554 * t + 0.4275,
            -0.0227 * t + 5.3251,
            0.1206 * t - 2.5771,
            -0.0670 * t + 0.3703,
        ],
        [
            -0.0193 * t - 0.2592,
            -0.0665 * t + 0.0008,
            -0.0004 * t + 0.2125,
            -0.0641 * t - 0.8989,
            -0.0033 * t + 0.0452,
        ],
        [
            -0.0167 * t - 0.2608,
            -0.0950 * t + 0.0092,
            -0.0079 * t + 0.2102,
            -0.0441 * t - 1.6537,
            -0.0109 * t + 0.0529,
        ],
    ]
}

/// The Perez function F(θ, γ) = (1 + A e^{B / cos θ})(1 + C e^{D γ} + E cos² γ).
fn perez(c: &[f32; 5], cos_theta: f32, gamma: f32) -> f32 {
    (1.0 + c[0] * (c[1] / cos_theta.max(0.01)).exp())
        * (1.0 + c[2] * (c[3] * gamma).exp() + c[4] * gamma.cos().powi(2))
}

/// Zenith luminance (cd/m²) and chromaticity at turbidity `t`, sun zenith
/// angle `ts` (Preetham et al., Appendix A.2).
fn zenith(t: f32, ts: f32) -> [f32; 3] {
    let chi = (4.0 / 9.0 - t / 120.0) * (std::f32::consts::PI - 2.0 * ts);
    let y = ((4.0453 * t - 4.9710) * chi.tan() - 0.2155 * t + 2.4192).max(0.0) * 1000.0;
    let (t2, s, s2, s3) = (t * t, ts, ts * ts, ts * ts * ts);
    let x = t2 * (0.00166 * s3 - 0.00375 * s2 + 0.00209 * s)
        + t * (-0.02903 * s3 + 0.06377 * s2 - 0.03202 * s + 0.00394)
        + (0.11693 * s3 - 0.21196 * s2 + 0.06052 * s + 0.25886);
    let yc = t2 * (0.00275 * s3 - 0.00610 * s2 + 0.00317 * s)
        + t * (-0.04214 * s3 + 0.08970 * s2 - 0.04153 * s + 0.00516)
        + (0.15346 * s3 - 0.26756 * s2 + 0.06670 * s + 0.26688);
    [y, x, yc]
}

/// Linear sRGB of CIE xyY, negative components clipped.
fn xyy_to_rgb(x: f32, y: f32, lum: f32) -> [f32; 3] {
    let y = y.max(1e-4);
    let (cx, cz) = (x * lum / y, (1.0 - x - y) * lum / y);
    [
        3.2406 * cx - 1.5372 * lum - 0.4986 * cz,
        -0.9689 * cx + 1.8758 * lum + 0.0415 * cz,
        0.0557 * cx - 0.2040 * lum + 1.0570 * cz,
    ]
    .map(|v| v.max(0.0))
}

impl Sky {
    /// The sun's zenith angle.
    pub fn sun_zenith(&self) -> f32 {
        self.up.dot(self.sun).clamp(-1.0, 1.0).acos()
    }

    /// The direct sun's transmittance per channel (R, G, B at 680, 550,
    /// 440 nm): Rayleigh optical depth 0.008735 λ^−4.08 plus the Ångström
    /// aerosol depth β λ^−1.3 with β = 0.04608 T − 0.04586, along the
    /// relative air mass of Kasten and Young (1989).
    pub fn sun_transmittance(&self) -> [f32; 3] {
        let zen_deg = self.sun_zenith().to_degrees().min(90.0);
        let mass =
            1.0 / (zen_deg.to_radians().cos() + 0.50572 * (96.07995 - zen_deg).powf(-1.6364));
        let beta = (0.04608 * self.turbidity - 0.04586).max(0.0);
        [0.68f32, 0.55, 0.44].map(|l| {
            let tau = 0.008735 * l.powf(-4.08) + beta * l.powf(-1.3);
            (-mass * tau).exp()
        })
    }

    /// The sky's radiance (cd/m², linear sRGB) towards unit `d` on the up
    /// side of the horizon, without the sun's disc.
    pub fn sky_radiance(&self, d: Vec3) -> [f32; 3] {
        let ts = self.sun_zenith().min(std::f32::consts::FRAC_PI_2);
        let cos_theta = self.up.dot(d).max(0.0);
        let gamma = d.dot(self.sun).clamp(-1.0, 1.0).acos();
        let k = perez_coefficients(self.turbidity);
        let z = zenith(self.turbidity, ts);
        let at = |c: &[f32; 5], zv: f32| zv * perez(c, cos_theta, gamma) / perez(c, 1.0, ts);
        xyy_to_rgb(at(&k[1], z[1]), at(&k[2], z[2]), at(&k[0], z[0]))
    }

    /// The sky alone (no sun disc, nothing below the horizon) as an
    /// `n`×`n` map, each texel averaged over 2×2 samples.
    pub fn sky_map(&self, n: usize) -> SphericalMap {
        SphericalMap::from_fn(n, 2, |d| {
            let d = Vec3::from(d);
            if self.up.dot(d) >= 0.0 {
                self.sky_radiance(d)
            } else {
                [0.0; 3]
            }
        })
    }

    /// The sky, its sun and the ground as an `n`×`n` map (each texel
    /// averaged over 2×2 samples; the sun's disc supersampled to keep its
    /// energy at any size).
    pub fn map(&self, n: usize) -> SphericalMap {
        let mut m = self.sky_map(n);
        let solid = std::f32::consts::TAU * (1.0 - self.sun_radius.cos());
        let tr = self.sun_transmittance();
        let sun_radiance = tr.map(|t| SOLAR_LUX * t / solid);
        add_disc(&mut m, self.sun, self.sun_radius, sun_radiance);
        // The ground: Lambertian under the irradiance of the sky and the
        // sun on a horizontal plane, E = Σ L cos θ dω over the map's upper
        // part, projected like the sky (2×2 samples a texel) so that a
        // texel on the horizon is part sky, part ground.
        let dw = texel_solid_angle(n);
        let mut e = [0f32; 3];
        for iy in 0..n {
            for ix in 0..n {
                let c = self.up.dot(Vec3::from(m.texel_direction(ix, iy)));
                if c > 0.0 {
                    let t = m.rgb[iy * n + ix];
                    for k in 0..3 {
                        e[k] += t[k] * c * dw;
                    }
                }
            }
        }
        let ground = [0, 1, 2].map(|k| self.ground_albedo[k] * e[k] / std::f32::consts::PI);
        let below = SphericalMap::from_fn(n, 2, |d| {
            if self.up.dot(Vec3::from(d)) < 0.0 {
                ground
            } else {
                [0.0; 3]
            }
        });
        for (t, g) in m.rgb.iter_mut().zip(&below.rgb) {
            for k in 0..3 {
                t[k] += g[k];
            }
        }
        m
    }
}

/// The unit direction `elevation` radians above the horizon of `up` (a
/// unit vector), at `azimuth` radians from a fixed direction on that
/// horizon.
pub fn direction_above(up: Vec3, azimuth: f32, elevation: f32) -> Vec3 {
    let h = up.any_orthonormal_vector();
    let h = (h * azimuth.cos() + up.cross(h) * azimuth.sin()).normalize();
    (h * elevation.cos() + up * elevation.sin()).normalize()
}

/// Adds a disc of angular radius `radius` (radians) and radiance `l` around
/// unit `dir` to `m`: the texels near it supersampled 16×16, then rescaled
/// so that the disc's energy is exactly 2π(1 − cos r)·l (a disc smaller than
/// a texel keeps its energy, in the texel nearest its centre).
pub fn add_disc(m: &mut SphericalMap, dir: Vec3, radius: f32, l: [f32; 3]) {
    let n = m.n;
    let texel_angle = (4.0 * std::f32::consts::PI / (n * n) as f32).sqrt();
    let cos_r = radius.cos();
    let reach = (radius + 2.0 * texel_angle).min(std::f32::consts::PI).cos();
    let mut cover = vec![0f32; n * n];
    let s = 16;
    for iy in 0..n {
        for ix in 0..n {
            if Vec3::from(m.texel_direction(ix, iy)).dot(dir) < reach {
                continue;
            }
            let mut hit = 0;
            for sy in 0..s {
                for sx in 0..s {
                    let p = [
                        (ix as f32 + (sx as f32 + 0.5) / s as f32) / n as f32,
                        (iy as f32 + (sy as f32 + 0.5) / s as f32) / n as f32,
                    ];
                    if Vec3::from(super::octahedral::square_to_sphere(p)).dot(dir) >= cos_r {
                        hit += 1;
                    }
                }
            }
            cover[iy * n + ix] = hit as f32 / (s * s) as f32;
        }
    }
    let dw = texel_solid_angle(n);
    let covered: f32 = cover.iter().sum::<f32>() * dw;
    let exact = std::f32::consts::TAU * (1.0 - cos_r);
    if covered <= 0.0 {
        let p = super::octahedral::sphere_to_square(dir.to_array());
        let (ix, iy) = (
            ((p[0] * n as f32) as usize).min(n - 1),
            ((p[1] * n as f32) as usize).min(n - 1),
        );
        cover[iy * n + ix] = exact / dw;
    } else {
        cover.iter_mut().for_each(|c| *c *= exact / covered);
    }
    for (t, c) in m.rgb.iter_mut().zip(&cover) {
        for k in 0..3 {
            t[k] += c * l[k];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sky(elev_deg: f32, t: f32) -> Sky {
        let e = elev_deg.to_radians();
        Sky {
            turbidity: t,
            up: Vec3::Z,
            sun: Vec3::new(e.cos(), 0.0, e.sin()),
            sun_radius: 1.0f32.to_radians(),
            ground_albedo: [0.2; 3],
        }
    }

    /// Direct sun over the sky's diffuse illuminance on the ground.
    fn sun_to_sky(t: f32, elev_deg: f32) -> f32 {
        let s = sky(elev_deg, t);
        let n = 64;
        let m = s.sky_map(n);
        let dw = texel_solid_angle(n);
        let e_sky: f32 = (0..n * n)
            .map(|i| m.rgb[i][1] * Vec3::from(m.texel_direction(i % n, i / n)).z.max(0.0) * dw)
            .sum();
        SOLAR_LUX * s.sun_transmittance()[1] * elev_deg.to_radians().sin() / e_sky
    }

    #[test]
    fn the_suns_share_grows_with_its_height_and_falls_with_haze() {
        // Measured on this model (green channel): T 2 gives 0.37, 1.09,
        // 2.38, 3.56 at 10°, 20°, 40°, 60°; T 6 gives 0.05 to 0.96. Clear
        // days measure 3–10 at 40° and up: the model's sky is the brighter
        // part, so a clear sun's share is the low end of real ones.
        let r = |t, e| sun_to_sky(t, e);
        assert!(r(2.0, 10.0) < r(2.0, 40.0) && r(2.0, 40.0) < r(2.0, 60.0));
        assert!(r(6.0, 40.0) < r(3.0, 40.0) && r(3.0, 40.0) < r(2.0, 40.0));
        assert!((1.5..5.0).contains(&r(2.0, 40.0)), "{}", r(2.0, 40.0));
    }

    #[test]
    fn the_sky_is_blue_overhead_and_brightest_near_the_sun() {
        let s = sky(45.0, 3.0);
        let zen = s.sky_radiance(Vec3::Z);
        // A clear sky's zenith is blue: more blue than red.
        assert!(zen[2] > 1.2 * zen[0], "{zen:?}");
        // Luminance near the sun (5° off it) exceeds the sky 90° away.
        let near = s.sky_radiance((s.sun + 0.09 * Vec3::Z).normalize());
        let far = s.sky_radiance(Vec3::Y);
        assert!(near[1] > 2.0 * far[1], "{near:?} {far:?}");
        // The model's zenith luminance at T = 3, sun 45° up: a few kcd/m².
        assert!((1_000.0..20_000.0).contains(&zen[1]), "{zen:?}");
    }

    #[test]
    fn a_low_sun_is_dimmer_and_redder_and_haze_dims_it() {
        let high = sky(60.0, 3.0).sun_transmittance();
        let low = sky(3.0, 3.0).sun_transmittance();
        let hazy = sky(60.0, 8.0).sun_transmittance();
        assert!(low[1] < 0.5 * high[1], "{low:?} {high:?}");
        assert!(
            low[0] / low[2] > 2.0 * high[0] / high[2],
            "{low:?} {high:?}"
        );
        assert!(hazy[1] < high[1]);
        assert!(high.iter().all(|&t| t > 0.0 && t < 1.0));
    }

    #[test]
    fn the_map_holds_the_suns_energy_and_a_lit_ground() {
        let s = sky(40.0, 4.0);
        let n = 64;
        let m = s.map(n);
        assert!(m.rgb.iter().flatten().all(|v| v.is_finite() && *v >= 0.0));
        // The sun's disc energy is its transmitted illuminance: the map's
        // integral exceeds the sky alone by it (the ground adds more).
        let solid = std::f32::consts::TAU * (1.0 - s.sun_radius.cos());
        let tr = s.sun_transmittance();
        let mut sky_only = s.sky_map(n);
        let before = sky_only.integral();
        add_disc(
            &mut sky_only,
            s.sun,
            s.sun_radius,
            tr.map(|t| SOLAR_LUX * t / solid),
        );
        let after = sky_only.integral();
        for k in 0..3 {
            let sun = (after[k] - before[k]) as f32;
            let want = SOLAR_LUX * tr[k];
            assert!((sun - want).abs() < 1e-3 * want, "{k}: {sun} vs {want}");
        }
        // The ground's radiance is albedo · E / π with E of the order of
        // the sun's horizontal illuminance (plus the sky's).
        let g = m.rgb[0]; // texel (0, 0): the square's corner is the −z pole
        let e_sun = SOLAR_LUX * tr[1] * 40f32.to_radians().sin();
        assert!(g[1] > 0.2 * e_sun / std::f32::consts::PI, "{g:?}");
        assert!(g[1] < 0.2 * 3.0 * e_sun / std::f32::consts::PI, "{g:?}");
    }
}
