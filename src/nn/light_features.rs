//! The light-side inputs a shading head may read beside the light's latent:
//! the normalised light's exact spherical-harmonic coefficients of bands
//! 1..=L, per channel ([`MlpSpec::light_sh`]).
//!
//! Why: the 192-number latent keeps a light's low frequencies only
//! approximately (the decoder is trained on a μ-law L1, which barely weighs
//! the energy the shading integrates), while bands 1..L are exact, cost one
//! projection per light, and rotate exactly. The first-layer split computes
//! the light's part of the first layer once per frame, so wider light rows
//! cost a frame nothing per pixel. Band 0 is left out: under the
//! per-channel light rule every channel has mean 1, so it is the same for
//! every light.
//!
//! Layout: channel-major, each channel's bands 1..=L in the order of
//! [`crate::basis::sh::eval`] (index l² + l + m), scaled by Y₀₀ = 1/√(4π) so a
//! map's band 0 would read as its mean.

use super::MlpSpec;
use crate::basis::sh;
use crate::sphere::octahedral::SphericalMap;
use crate::sphere::rotation::Mat3;

/// Numbers the features of degree `l_max` take: 3 · ((L + 1)² − 1) (0 for none).
pub fn count(l_max: usize) -> usize {
    3 * (sh::count(l_max) - 1)
}

/// Computes and rotates the light features of one degree at one map size.
pub struct LightFeatures {
    l_max: usize,
    projector: Option<sh::Projector>,
}

impl LightFeatures {
    /// For a head's spec (no features when `spec.light_sh` is 0) and `n`×`n` maps.
    pub fn new(spec: &MlpSpec, n: usize) -> LightFeatures {
        Self::with_degree(spec.light_sh, n)
    }

    /// SH bands 1..=`l_max` of N×N maps.
    pub fn with_degree(l_max: usize, n: usize) -> LightFeatures {
        LightFeatures {
            l_max,
            projector: (l_max > 0).then(|| sh::Projector::new(l_max, n)),
        }
    }

    /// The highest band (0: no features).
    pub fn degree(&self) -> usize {
        self.l_max
    }

    /// Numbers per light.
    pub fn width(&self) -> usize {
        count(self.l_max)
    }

    /// The features of each (already normalised) map; empty rows when the
    /// degree is 0.
    pub fn of(&self, maps: &[SphericalMap]) -> Vec<Vec<f32>> {
        let Some(p) = &self.projector else {
            return vec![Vec::new(); maps.len()];
        };
        let s = (1.0 / (4.0 * std::f64::consts::PI).sqrt()) as f32;
        p.project(maps)
            .iter()
            .map(|c| {
                c.iter()
                    .flat_map(|ch| ch[1..].iter().map(|x| x * s))
                    .collect()
            })
            .collect()
    }

    /// The features of the light rotated by `r` (acting on directions, the
    /// convention of [`crate::sphere::rotation`]), from the unrotated ones:
    /// the exact SH rotation, band by band.
    pub fn rotate(&self, features: &[f32], r: &Mat3) -> Vec<f32> {
        if self.l_max == 0 {
            return Vec::new();
        }
        let rot = sh::Rotation::new(&r.map(|row| row.map(|v| v as f64)), self.l_max);
        let per = sh::count(self.l_max) - 1;
        features
            .chunks(per)
            .flat_map(|ch| {
                let mut c = vec![0f64; per + 1];
                for (o, &x) in c[1..].iter_mut().zip(ch) {
                    *o = x as f64;
                }
                rot.apply(&c)[1..]
                    .iter()
                    .map(|&x| x as f32)
                    .collect::<Vec<_>>()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sphere::rotation::axis_angle;

    /// A map with structure in every band: two coloured lobes.
    fn lobes(n: usize) -> SphericalMap {
        let mut m = SphericalMap::zeros(n);
        for y in 0..n {
            for x in 0..n {
                let d = m.texel_direction(x, y);
                let a = (d[0] * 0.6 + d[2] * 0.8).max(0.0).powi(8);
                let b = (-d[1]).max(0.0).powi(3);
                m.rgb[y * n + x] = [1.0 + 4.0 * a, 0.5 + 2.0 * b, 0.2 + a + b];
            }
        }
        m
    }

    /// Rotating the features equals projecting the resampled rotated map,
    /// within the resampling's error at 64×64 (bilinear lookups of smooth
    /// lobes: a few 1e-3 of the mean), and the count matches the spec rule.
    #[test]
    fn rotated_features_match_the_rotated_map() {
        let n = 64;
        let f = LightFeatures::with_degree(3, n);
        let m = lobes(n);
        let r = axis_angle([0.3, 1.0, -0.2], 1.1);
        let rotated = m.rotated(&r, 2);
        let a = f.rotate(&f.of(std::slice::from_ref(&m))[0], &r);
        let b = &f.of(std::slice::from_ref(&rotated))[0];
        assert_eq!(a.len(), count(3));
        assert_eq!(b.len(), count(3));
        let worst = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(
            worst < 5e-3,
            "rotated features differ from the rotated map's by {worst}"
        );
        // And they are not trivially equal to the unrotated ones.
        let before = &f.of(std::slice::from_ref(&m))[0];
        let moved = a
            .iter()
            .zip(before)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(
            moved > 0.05,
            "the rotation changed the features by only {moved}"
        );
    }

    /// The batched fp32 projection agrees with the per-texel f64 one
    /// (`sh::project`): fp32 sums of 64² terms, ~1e-6·√N² relative; 1e-4 of
    /// the map's mean is that with headroom.
    #[test]
    fn features_are_the_scaled_sh_bands_of_the_map() {
        let n = 64;
        let m = lobes(n);
        let f = LightFeatures::with_degree(2, n)
            .of(std::slice::from_ref(&m))
            .remove(0);
        let exact = sh::project(&m, 2);
        let y00 = 1.0 / (4.0 * std::f64::consts::PI).sqrt();
        for ch in 0..3 {
            for i in 1..9 {
                let want = exact[ch][i] * y00;
                let got = f[ch * 8 + i - 1] as f64;
                assert!(
                    (got - want).abs() < 1e-4,
                    "channel {ch} coefficient {i}: {got} vs {want}"
                );
            }
        }
    }

    #[test]
    fn degree_zero_has_no_features() {
        let f = LightFeatures::with_degree(0, 16);
        assert_eq!(f.width(), 0);
        assert!(f.of(&[lobes(16)])[0].is_empty());
    }
}
