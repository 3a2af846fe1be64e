//! The classical bases the neural basis functions are measured against.

pub mod haar;
pub mod sg;
pub mod sh;

use crate::sphere::octahedral::SphericalMap;
use crate::sphere::rotation::Mat3;

/// One interface for every representation of a spherical function (and,
/// later, the neural basis): what the comparisons call.
pub trait Basis {
    /// The stored representation of an RGB map.
    type Coeffs: Clone;
    /// A short name for tables (`sh`, `haar`, `sg`).
    fn name(&self) -> &'static str;
    /// The representation of an RGB map.
    fn project(&self, map: &SphericalMap) -> Self::Coeffs;
    /// The map an N×N octahedral map holds back from `c`.
    fn reconstruct(&self, c: &Self::Coeffs, n: usize) -> SphericalMap;
    /// The representation of f(R⁻¹ω).
    fn rotate(&self, c: &Self::Coeffs, r: &Mat3) -> Self::Coeffs;
    /// ∫ f g dω per channel.
    fn dpi(&self, a: &Self::Coeffs, b: &Self::Coeffs) -> [f64; 3];
    /// ∫ f g h dω per channel.
    fn tpi(&self, a: &Self::Coeffs, b: &Self::Coeffs, c: &Self::Coeffs) -> [f64; 3];
    /// Numbers stored per channel (wavelet indices count, as in the paper).
    fn storage_floats(&self, c: &Self::Coeffs) -> usize;
}

fn map_from(n: usize, f: impl Fn([f64; 3]) -> [f64; 3]) -> SphericalMap {
    let mut m = SphericalMap::zeros(n);
    for iy in 0..n {
        for ix in 0..n {
            let d = m.texel_direction(ix, iy);
            m.rgb[iy * n + ix] = f([d[0] as f64, d[1] as f64, d[2] as f64]).map(|v| v as f32);
        }
    }
    m
}

fn mat64(r: &Mat3) -> [[f64; 3]; 3] {
    r.map(|row| row.map(|v| v as f64))
}

/// Spherical harmonics of degrees 0..=l_max ((l_max+1)² per channel).
pub struct ShBasis {
    /// The highest band.
    pub l_max: usize,
    gaunt: std::sync::OnceLock<sh::Gaunt>,
}

impl ShBasis {
    /// SH to degree `l_max`.
    pub fn new(l_max: usize) -> ShBasis {
        ShBasis {
            l_max,
            gaunt: std::sync::OnceLock::new(),
        }
    }
}

impl Basis for ShBasis {
    type Coeffs = [Vec<f64>; 3];
    fn name(&self) -> &'static str {
        "sh"
    }
    fn project(&self, map: &SphericalMap) -> Self::Coeffs {
        sh::project(map, self.l_max)
    }
    fn reconstruct(&self, c: &Self::Coeffs, n: usize) -> SphericalMap {
        map_from(n, |d| {
            [0, 1, 2].map(|ch| sh::reconstruct(&c[ch], self.l_max, d))
        })
    }
    fn rotate(&self, c: &Self::Coeffs, r: &Mat3) -> Self::Coeffs {
        let rot = sh::Rotation::new(&mat64(r), self.l_max);
        [rot.apply(&c[0]), rot.apply(&c[1]), rot.apply(&c[2])]
    }
    fn dpi(&self, a: &Self::Coeffs, b: &Self::Coeffs) -> [f64; 3] {
        [0, 1, 2].map(|ch| sh::dpi(&a[ch], &b[ch]))
    }
    fn tpi(&self, a: &Self::Coeffs, b: &Self::Coeffs, c: &Self::Coeffs) -> [f64; 3] {
        let g = self.gaunt.get_or_init(|| sh::Gaunt::new(self.l_max));
        [0, 1, 2].map(|ch| g.tpi(&a[ch], &b[ch], &c[ch]))
    }
    fn storage_floats(&self, _: &Self::Coeffs) -> usize {
        sh::count(self.l_max)
    }
}

/// Haar wavelets: scaling + the `k` largest details per channel.
pub struct HaarBasis {
    /// Details kept per channel besides the scaling coefficient.
    pub k: usize,
}

impl Basis for HaarBasis {
    type Coeffs = [haar::Sparse; 3];
    fn name(&self) -> &'static str {
        "wavelet"
    }
    fn project(&self, map: &SphericalMap) -> Self::Coeffs {
        let c = haar::project(map);
        [0, 1, 2].map(|ch| haar::truncate(&c[ch], map.n, self.k))
    }
    fn reconstruct(&self, c: &Self::Coeffs, n: usize) -> SphericalMap {
        assert_eq!(n, c[0].n, "wavelets reconstruct at their own resolution");
        let rec = [0, 1, 2].map(|ch| haar::reconstruct(&c[ch]));
        let mut m = SphericalMap::zeros(n);
        for (i, v) in m.rgb.iter_mut().enumerate() {
            *v = [rec[0][i] as f32, rec[1][i] as f32, rec[2][i] as f32];
        }
        m
    }
    /// No closed form: reconstruct, rotate the map, re-project, re-truncate
    /// (that cost is part of the comparison).
    fn rotate(&self, c: &Self::Coeffs, r: &Mat3) -> Self::Coeffs {
        let m = self
            .reconstruct(c, c[0].n)
            .rotated(r, SphericalMap::ROTATION_SAMPLES);
        self.project(&m)
    }
    fn dpi(&self, a: &Self::Coeffs, b: &Self::Coeffs) -> [f64; 3] {
        [0, 1, 2].map(|ch| haar::dpi(&a[ch], &b[ch]))
    }
    fn tpi(&self, a: &Self::Coeffs, b: &Self::Coeffs, c: &Self::Coeffs) -> [f64; 3] {
        [0, 1, 2].map(|ch| haar::tpi(&a[ch], &b[ch], &c[ch]))
    }
    fn storage_floats(&self, c: &Self::Coeffs) -> usize {
        c[0].storage_floats()
    }
}

/// Spherical Gaussians: `lobes` fitted per channel.
pub struct SgBasis {
    /// Lobes per channel.
    pub lobes: usize,
    /// Optimisation steps of the fit.
    pub steps: usize,
}

impl Basis for SgBasis {
    type Coeffs = [Vec<sg::Lobe>; 3];
    fn name(&self) -> &'static str {
        "sg"
    }
    fn project(&self, map: &SphericalMap) -> Self::Coeffs {
        sg::fit_channels(map, self.lobes, self.steps)
    }
    fn reconstruct(&self, c: &Self::Coeffs, n: usize) -> SphericalMap {
        map_from(n, |d| [0, 1, 2].map(|ch| sg::eval(&c[ch], d)[ch]))
    }
    fn rotate(&self, c: &Self::Coeffs, r: &Mat3) -> Self::Coeffs {
        let r = mat64(r);
        [0, 1, 2].map(|ch| sg::rotate(&c[ch], &r))
    }
    fn dpi(&self, a: &Self::Coeffs, b: &Self::Coeffs) -> [f64; 3] {
        [0, 1, 2].map(|ch| sg::dpi(&a[ch], &b[ch])[ch])
    }
    fn tpi(&self, a: &Self::Coeffs, b: &Self::Coeffs, c: &Self::Coeffs) -> [f64; 3] {
        [0, 1, 2].map(|ch| sg::tpi(&a[ch], &b[ch], &c[ch])[ch])
    }
    fn storage_floats(&self, c: &Self::Coeffs) -> usize {
        sg::storage_floats(c[0].len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sphere::octahedral;
    use crate::sphere::rotation::axis_angle;

    /// Every basis through the one interface on smooth maps: its products
    /// approach the ground truth, identity rotation changes nothing, and
    /// rotating the representation is close to representing the rotated map.
    fn check<B: Basis>(b: &B, tol: f64) {
        let f = SphericalMap::from_fn(32, 2, |d| [1.2 + d[2], 1.0 + 0.5 * d[0], 0.8 + 0.3 * d[1]]);
        let g = SphericalMap::from_fn(32, 2, |d| [1.0 + 0.5 * d[1], 1.5 - d[2] * 0.5, 1.0]);
        let (cf, cg) = (b.project(&f), b.project(&g));
        let gt = octahedral::dpi(&f, &g);
        let got = b.dpi(&cf, &cg);
        let gt3 = octahedral::tpi(&f, &g, &f);
        let got3 = b.tpi(&cf, &cg, &cf);
        for c in 0..3 {
            assert!(
                (got[c] - gt[c]).abs() < tol * gt[c],
                "{} dpi {c}: {} vs {}",
                b.name(),
                got[c],
                gt[c]
            );
            assert!(
                (got3[c] - gt3[c]).abs() < tol * gt3[c],
                "{} tpi {c}: {} vs {}",
                b.name(),
                got3[c],
                gt3[c]
            );
        }
        let id = b.rotate(&cf, &[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        assert!(
            f.relative_l2(&b.reconstruct(&id, 32)) < f.relative_l2(&b.reconstruct(&cf, 32)) + tol
        );
        // Rotating the representation is about as good as representing the
        // rotated map directly (the basis's own approximation error).
        let r = axis_angle([1.0, 0.5, 0.2], 0.7);
        let rf = f.rotated(&r, 2);
        let via_repr = rf.relative_l2(&b.reconstruct(&b.rotate(&cf, &r), 32));
        let direct = rf.relative_l2(&b.reconstruct(&b.project(&rf), 32));
        assert!(
            via_repr < 1.5 * direct + 0.01,
            "{} rotation: {via_repr} vs direct {direct}",
            b.name()
        );
        assert!(
            (60..=64).contains(&b.storage_floats(&cf)),
            "{}: {}",
            b.name(),
            b.storage_floats(&cf)
        );
    }

    #[test]
    fn every_basis_through_one_interface() {
        check(&ShBasis::new(7), 1e-3);
        check(&HaarBasis { k: 31 }, 0.02);
        check(
            &SgBasis {
                lobes: 16,
                steps: 300,
            },
            0.05,
        );
    }
}
