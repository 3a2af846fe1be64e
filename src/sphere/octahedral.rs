//! Clarberg's equal-area octahedral mapping (2008), as in pbrt-v4's
//! `EqualAreaSquareToSphere` / `EqualAreaSphereToSquare`, its border wrap,
//! and `SphericalMap`, an N×N map of RGB values over the sphere.
//!
//! Convention: p ∈ \[0,1\]², texel (ix, iy) of an N×N map covers
//! [ix/N, (ix+1)/N) × [iy/N, (iy+1)/N) and is stored at index iy·N + ix.
//! Every texel covers the same solid angle 4π/N² (|det J| = 4π on \[0,1\]²).

use std::f32::consts::{FRAC_PI_2, FRAC_PI_4, PI};

use crate::error::{Error, Result};

/// Square → sphere (docs/architecture.md, "The sphere").
pub fn square_to_sphere(p: [f32; 2]) -> [f32; 3] {
    let u = 2.0 * p[0] - 1.0;
    let v = 2.0 * p[1] - 1.0;
    let (up, vp) = (u.abs(), v.abs());
    let sd = 1.0 - (up + vp);
    let d = sd.abs();
    let r = 1.0 - d;
    let phi = if r == 0.0 { 1.0 } else { (vp - up) / r + 1.0 } * FRAC_PI_4;
    let z = (1.0 - r * r).copysign(sd);
    let (s, c) = phi.sin_cos();
    let k = r * (2.0 - r * r).max(0.0).sqrt();
    [c.copysign(u) * k, s.copysign(v) * k, z]
}

/// Sphere → square (docs/architecture.md, "The sphere"); `d` need not be normalised.
pub fn sphere_to_square(d: [f32; 3]) -> [f32; 2] {
    let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let (x, y, z) = (d[0] / l, d[1] / l, d[2] / l);
    let (xa, ya, za) = (x.abs(), y.abs(), z.abs());
    let r = (1.0 - za).max(0.0).sqrt();
    let (a, b) = (xa.max(ya), xa.min(ya));
    let mut phi = if a == 0.0 {
        0.0
    } else {
        (b / a).atan() / FRAC_PI_2
    };
    if xa < ya {
        phi = 1.0 - phi;
    }
    let mut v = phi * r;
    let mut u = r - v;
    if z < 0.0 {
        (u, v) = (1.0 - v, 1.0 - u);
    }
    u = u.copysign(x);
    v = v.copysign(y);
    [(u + 1.0) * 0.5, (v + 1.0) * 0.5]
}

/// The border wrap of the equal-area square: a point just outside an edge
/// maps to the point across that edge of the octahedron, so that
/// `square_to_sphere(wrap(p))` continues `square_to_sphere` over the border.
pub fn wrap(mut p: [f32; 2]) -> [f32; 2] {
    for _ in 0..2 {
        if p[0] < 0.0 {
            p = [-p[0], 1.0 - p[1]];
        } else if p[0] > 1.0 {
            p = [2.0 - p[0], 1.0 - p[1]];
        }
        if p[1] < 0.0 {
            p = [1.0 - p[0], -p[1]];
        } else if p[1] > 1.0 {
            p = [1.0 - p[0], 2.0 - p[1]];
        }
    }
    p
}

/// Solid angle of one texel of an N×N map.
pub fn texel_solid_angle(n: usize) -> f32 {
    4.0 * PI / (n * n) as f32
}

/// An N×N equal-area octahedral map of RGB values.
#[derive(Clone, Debug, PartialEq)]
pub struct SphericalMap {
    /// Map size N (N × N texels).
    pub n: usize,
    /// Row-major: index iy·N + ix.
    pub rgb: Vec<[f32; 3]>,
}

impl SphericalMap {
    /// The default resolution (3×128×128).
    pub const DEFAULT_N: usize = 128;

    /// Lookups per texel side when a light is rotated for what is compared
    /// against it (the ground truth, a bake's targets, a basis without a
    /// closed-form rotation). A sun of one texel spreads over the bilinear
    /// footprint; too few lookups per texel sample that footprint unevenly,
    /// so the sun's energy, and a sunlit frame's brightness, would change
    /// with the angle. 8×8 keep it within a fraction of a percent at every
    /// angle and a constant map exactly constant.
    pub const ROTATION_SAMPLES: usize = 8;

    /// A black N × N map.
    pub fn zeros(n: usize) -> SphericalMap {
        SphericalMap {
            n,
            rgb: vec![[0.0; 3]; n * n],
        }
    }

    /// Texel centre in \[0,1\]².
    pub fn texel_center(&self, ix: usize, iy: usize) -> [f32; 2] {
        [
            (ix as f32 + 0.5) / self.n as f32,
            (iy as f32 + 0.5) / self.n as f32,
        ]
    }

    /// Direction of a texel's centre.
    pub fn texel_direction(&self, ix: usize, iy: usize) -> [f32; 3] {
        square_to_sphere(self.texel_center(ix, iy))
    }

    /// The map at `n / k` by averaging k×k texel blocks: exact box filtering
    /// (every texel of the equal-area map spans the same solid angle, and a
    /// coarse texel is the union of its fine ones), so integrals are kept.
    /// `k` must divide `n`.
    pub fn downsample(&self, k: usize) -> SphericalMap {
        assert!(
            k > 0 && self.n.is_multiple_of(k),
            "downsample {} by {k}",
            self.n
        );
        let m = self.n / k;
        let mut out = SphericalMap::zeros(m);
        let w = 1.0 / (k * k) as f32;
        for iy in 0..self.n {
            for ix in 0..self.n {
                let v = self.rgb[iy * self.n + ix];
                let o = &mut out.rgb[(iy / k) * m + ix / k];
                for c in 0..3 {
                    o[c] += v[c] * w;
                }
            }
        }
        out
    }

    /// Projects `f` by averaging `s`×`s` stratified samples per texel, so a
    /// feature smaller than a texel keeps its energy.
    /// Rows run on rayon's threads; a texel's value does not depend on them.
    pub fn from_fn(n: usize, s: usize, f: impl Fn([f32; 3]) -> [f32; 3] + Sync) -> SphericalMap {
        use rayon::prelude::*;
        let mut m = SphericalMap::zeros(n);
        m.rgb
            .par_chunks_mut(n.max(1))
            .enumerate()
            .for_each(|(iy, row)| texel_row(n, s, iy, row, &f));
        m
    }

    /// ∫ f dω per channel, by the equal-area quadrature (4π/N²) Σ f.
    pub fn integral(&self) -> [f64; 3] {
        let dw = texel_solid_angle(self.n) as f64;
        let mut s = [0f64; 3];
        for v in &self.rgb {
            for c in 0..3 {
                s[c] += v[c] as f64 * dw;
            }
        }
        s
    }

    /// Bilinear lookup at a direction, with the border wrap.
    pub fn lookup(&self, d: [f32; 3]) -> [f32; 3] {
        let p = sphere_to_square(d);
        let n = self.n as f32;
        let (fx, fy) = (p[0] * n - 0.5, p[1] * n - 0.5);
        let (x0, y0) = (fx.floor(), fy.floor());
        let (tx, ty) = (fx - x0, fy - y0);
        let mut out = [0f32; 3];
        // Away from the border the four texels are the plain neighbours (the
        // wrap below is then the identity and picks the same ones).
        let last = n - 2.0;
        if x0 >= 0.0 && y0 >= 0.0 && x0 <= last && y0 <= last {
            let i = y0 as usize * self.n + x0 as usize;
            let (a, b) = (self.rgb[i], self.rgb[i + 1]);
            let (c, d) = (self.rgb[i + self.n], self.rgb[i + self.n + 1]);
            let (wx0, wy0) = (1.0 - tx, 1.0 - ty);
            for ch in 0..3 {
                // The wrapping loop's products and order of sums, so both
                // paths agree bit for bit.
                out[ch] =
                    0.0 + a[ch] * wx0 * wy0 + b[ch] * tx * wy0 + c[ch] * wx0 * ty + d[ch] * tx * ty;
            }
            return out;
        }
        self.lookup_wrapped(x0, y0, tx, ty)
    }

    /// The bilinear sum of [`SphericalMap::lookup`] with every neighbour
    /// through the border wrap.
    fn lookup_wrapped(&self, x0: f32, y0: f32, tx: f32, ty: f32) -> [f32; 3] {
        let n = self.n as f32;
        let mut out = [0f32; 3];
        for (dy, wy) in [(0.0, 1.0 - ty), (1.0, ty)] {
            for (dx, wx) in [(0.0, 1.0 - tx), (1.0, tx)] {
                let q = wrap([(x0 + dx + 0.5) / n, (y0 + dy + 0.5) / n]);
                let ix = ((q[0] * n) as usize).min(self.n - 1);
                let iy = ((q[1] * n) as usize).min(self.n - 1);
                let v = self.rgb[iy * self.n + ix];
                for c in 0..3 {
                    out[c] += v[c] * wx * wy;
                }
            }
        }
        out
    }

    /// Checks every texel: NaN/Inf is an error with the count; negative values
    /// are clamped to 0 and their count returned (for a warning).
    pub fn sanitize(&mut self, what: &str) -> Result<usize> {
        let bad = self.rgb.iter().flatten().filter(|v| !v.is_finite()).count();
        if bad > 0 {
            return Err(Error::arg(
                what,
                format!("{bad} texel values are NaN or infinite"),
            ));
        }
        let mut neg = 0;
        for v in self.rgb.iter_mut().flatten() {
            if *v < 0.0 {
                *v = 0.0;
                neg += 1;
            }
        }
        Ok(neg)
    }

    /// Channels-last rows for the kernels (n·n rows of 3), as a flat vector.
    pub fn to_rows(&self) -> Vec<f32> {
        self.rgb.iter().flatten().copied().collect()
    }

    /// The `n`×`n` maps of consecutive channels-last rows (the inverse of
    /// [`SphericalMap::to_rows`], map after map); a partial last map is dropped.
    pub fn from_rows(n: usize, rows: &[f32]) -> Vec<SphericalMap> {
        rows.chunks_exact(n * n * 3)
            .map(|c| SphericalMap {
                n,
                rgb: c.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
            })
            .collect()
    }
}

/// Row `iy` of [`SphericalMap::from_fn`]: each texel the mean of `s`×`s`
/// stratified samples of `f`.
fn texel_row(
    n: usize,
    s: usize,
    iy: usize,
    row: &mut [[f32; 3]],
    f: impl Fn([f32; 3]) -> [f32; 3],
) {
    let s = s.max(1);
    let w = 1.0 / (s * s) as f32;
    for (ix, texel) in row.iter_mut().enumerate() {
        let mut acc = [0f32; 3];
        for sy in 0..s {
            for sx in 0..s {
                let p = [
                    (ix as f32 + (sx as f32 + 0.5) / s as f32) / n as f32,
                    (iy as f32 + (sy as f32 + 0.5) / s as f32) / n as f32,
                ];
                let v = f(square_to_sphere(p));
                for c in 0..3 {
                    acc[c] += v[c] * w;
                }
            }
        }
        *texel = acc;
    }
}

/// Ground truth by the equal-area quadrature: ∫ f g dω per channel.
pub fn dpi(f: &SphericalMap, g: &SphericalMap) -> [f64; 3] {
    assert_eq!(f.n, g.n, "maps of one resolution");
    let dw = texel_solid_angle(f.n) as f64;
    let mut s = [0f64; 3];
    for (a, b) in f.rgb.iter().zip(&g.rgb) {
        for c in 0..3 {
            s[c] += a[c] as f64 * b[c] as f64 * dw;
        }
    }
    s
}

/// Ground truth by the equal-area quadrature: ∫ f g h dω per channel.
pub fn tpi(f: &SphericalMap, g: &SphericalMap, h: &SphericalMap) -> [f64; 3] {
    assert!(f.n == g.n && g.n == h.n, "maps of one resolution");
    let dw = texel_solid_angle(f.n) as f64;
    let mut s = [0f64; 3];
    for ((a, b), e) in f.rgb.iter().zip(&g.rgb).zip(&h.rgb) {
        for c in 0..3 {
            s[c] += a[c] as f64 * b[c] as f64 * e[c] as f64 * dw;
        }
    }
    s
}

impl SphericalMap {
    /// The map of f(R⁻¹ω) (R acting on column vectors): each texel averages
    /// `s`×`s` bilinear lookups of f at R⁻¹ of its sample directions.
    pub fn rotated(&self, r: &crate::sphere::rotation::Mat3, s: usize) -> SphericalMap {
        let rt = [
            [r[0][0], r[1][0], r[2][0]],
            [r[0][1], r[1][1], r[2][1]],
            [r[0][2], r[1][2], r[2][2]],
        ];
        SphericalMap::from_fn(self.n, s, |d| {
            self.lookup(crate::sphere::rotation::apply(&rt, d))
        })
    }

    /// Relative L2 error of `approx` against this map (reconstruction error).
    pub fn relative_l2(&self, approx: &SphericalMap) -> f64 {
        let (mut num, mut den) = (0f64, 0f64);
        for (a, b) in self.rgb.iter().zip(&approx.rgb) {
            for c in 0..3 {
                num += (a[c] as f64 - b[c] as f64).powi(2);
                den += (a[c] as f64).powi(2);
            }
        }
        (num / den.max(1e-300)).sqrt()
    }
}

/// The octahedral wrap of texel (iy, ix) on an n × n map: the texel a
/// neighbour past the border wraps to (docs/architecture.md, "The sphere").
pub fn wrap_texel(mut iy: i64, mut ix: i64, n: i64) -> (i64, i64) {
    for _ in 0..2 {
        if ix < 0 {
            ix = -1 - ix;
            iy = n - 1 - iy;
        } else if ix >= n {
            ix = 2 * n - 1 - ix;
            iy = n - 1 - iy;
        }
        if iy < 0 {
            iy = -1 - iy;
            ix = n - 1 - ix;
        } else if iy >= n {
            iy = 2 * n - 1 - iy;
            ix = n - 1 - ix;
        }
    }
    (iy, ix)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn norm(d: [f32; 3]) -> f32 {
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    }

    fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
        norm([a[0] - b[0], a[1] - b[1], a[2] - b[2]])
    }

    /// SplitMix64 in [0, 1).
    fn rng(seed: u64) -> impl FnMut() -> f32 {
        let mut s = seed;
        move || {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
        }
    }

    #[test]
    fn round_trips_both_ways() {
        let mut r = rng(1);
        for _ in 0..100_000 {
            let p = [r(), r()];
            let d = square_to_sphere(p);
            assert!((norm(d) - 1.0).abs() < 1e-5, "{p:?} -> {d:?}");
            let q = sphere_to_square(d);
            assert!(
                (q[0] - p[0]).abs() < 2e-5 && (q[1] - p[1]).abs() < 2e-5,
                "{p:?} -> {q:?}"
            );
        }
        // The poles and the octahedron's corners.
        assert!(dist(square_to_sphere([0.5, 0.5]), [0.0, 0.0, 1.0]) < 1e-6);
        for c in [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]] {
            assert!(dist(square_to_sphere(c), [0.0, 0.0, -1.0]) < 1e-3, "{c:?}");
        }
    }

    #[test]
    fn equal_area_by_monte_carlo() {
        // Uniform directions on the sphere land uniformly in the square: with
        // 16×16 cells and 2.56M samples, each cell expects 10,000 ± 100 (σ);
        // allow 6σ for the maximum over 256 cells.
        let n = 16;
        let samples = 2_560_000;
        let mut count = vec![0u32; n * n];
        let mut r = rng(2);
        for _ in 0..samples {
            let z = 2.0 * r() - 1.0;
            let phi = 2.0 * PI * r();
            let s = (1.0 - z * z).max(0.0).sqrt();
            let p = sphere_to_square([s * phi.cos(), s * phi.sin(), z]);
            let (ix, iy) = (
                ((p[0] * n as f32) as usize).min(n - 1),
                ((p[1] * n as f32) as usize).min(n - 1),
            );
            count[iy * n + ix] += 1;
        }
        let expect = samples as f32 / (n * n) as f32;
        for (i, &c) in count.iter().enumerate() {
            assert!(
                (c as f32 - expect).abs() < 6.0 * expect.sqrt(),
                "cell {i}: {c} vs {expect}"
            );
        }
        // And the quadrature integrates a constant exactly.
        let m = SphericalMap::from_fn(9, 1, |_| [1.0, 2.0, 0.5]);
        let i = m.integral();
        assert!((i[0] - 4.0 * std::f64::consts::PI).abs() < 1e-4);
    }

    #[test]
    fn wrap_continues_the_map_across_every_edge_and_corner() {
        // Just outside the square, the wrapped point's direction is the
        // continuation of the nearby direction inside.
        let e = 1e-3;
        let mut r = rng(3);
        for _ in 0..2000 {
            let t = r() * 0.98 + 0.01;
            for (outside, inside) in [
                ([-e, t], [e, t]),
                ([1.0 + e, t], [1.0 - e, t]),
                ([t, -e], [t, e]),
                ([t, 1.0 + e], [t, 1.0 - e]),
            ] {
                let a = square_to_sphere(wrap(outside));
                let b = square_to_sphere(inside);
                assert!(
                    dist(a, b) < 2e-2,
                    "{outside:?} -> {:?}: {a:?} vs {b:?}",
                    wrap(outside)
                );
                let w = wrap(outside);
                assert!((0.0..=1.0).contains(&w[0]) && (0.0..=1.0).contains(&w[1]));
            }
        }
        // Corners: all four corner neighbourhoods are around the south pole.
        for c in [[-e, -e], [1.0 + e, -e], [-e, 1.0 + e], [1.0 + e, 1.0 + e]] {
            assert!(
                dist(square_to_sphere(wrap(c)), [0.0, 0.0, -1.0]) < 1e-2,
                "{c:?}"
            );
        }
        // The discrete texel wrap of the convolution kernel agrees with this one.
        let n = 8i64;
        for iy in -1..=n {
            for ix in -1..=n {
                let w = wrap([(ix as f32 + 0.5) / n as f32, (iy as f32 + 0.5) / n as f32]);
                let want = ((w[1] * n as f32) as i64, (w[0] * n as f32) as i64);
                assert_eq!(wrap_texel(iy, ix, n), want);
            }
        }
    }

    #[test]
    fn supersampling_keeps_a_small_suns_energy() {
        // A disc of 0.5° radius (smaller than a 128² texel, 1.6° wide) with
        // radiance L: its integral is L·2π(1−cos θ). 32×32 samples per texel
        // (0.05° apart) resolve its edge; the error is the samples straddling
        // the rim, a few per mille, well inside 1 %.
        let theta = 0.5f32.to_radians();
        let l = 1e5f32;
        let sun = [0.3f32, 0.4, (1.0f32 - 0.25).sqrt()];
        let m = SphericalMap::from_fn(128, 32, |d| {
            let c = d[0] * sun[0] + d[1] * sun[1] + d[2] * sun[2];
            if c >= theta.cos() { [l; 3] } else { [0.0; 3] }
        });
        let want = l as f64 * 2.0 * std::f64::consts::PI * (1.0 - (theta as f64).cos());
        let got = m.integral()[0];
        assert!((got - want).abs() < 0.01 * want, "{got} vs {want}");
    }

    #[test]
    fn sanitize_refuses_nan_and_clamps_negatives() {
        let mut m = SphericalMap::zeros(4);
        m.rgb[3] = [-1.0, 2.0, -0.5];
        assert_eq!(m.sanitize("env").unwrap(), 2);
        assert_eq!(m.rgb[3], [0.0, 2.0, 0.0]);
        m.rgb[5][1] = f32::NAN;
        m.rgb[6][0] = f32::INFINITY;
        let e = m.sanitize("env.hdr").unwrap_err().to_string();
        assert!(e.contains("env.hdr") && e.contains("2 texel values"), "{e}");
    }

    #[test]
    fn ground_truth_products_and_rotation() {
        use crate::sphere::rotation::{apply, axis_angle};
        let f = |d: [f32; 3]| [1.0 + d[2], 1.0 + d[0] * 0.5, 2.0];
        let m = SphericalMap::from_fn(64, 2, f);
        let one = SphericalMap::from_fn(64, 1, |_| [1.0; 3]);
        // ∫(1 + z) = 4π, ∫(1 + z)² = 4π + 4π/3.
        let p4 = 4.0 * std::f64::consts::PI;
        assert!((dpi(&m, &one)[0] - p4).abs() < 1e-4 * p4);
        assert!((dpi(&m, &m)[0] - (p4 + p4 / 3.0)).abs() < 2e-3 * p4);
        assert!((tpi(&m, &one, &one)[2] - 2.0 * p4).abs() < 1e-4 * p4);
        // Rotating a smooth map is the map of the rotated function, and back.
        let r = axis_angle([0.2, 1.0, 0.4], 0.8);
        let rot = m.rotated(&r, 2);
        let rt = [
            [r[0][0], r[1][0], r[2][0]],
            [r[0][1], r[1][1], r[2][1]],
            [r[0][2], r[1][2], r[2][2]],
        ];
        let want = SphericalMap::from_fn(64, 2, |d| f(apply(&rt, d)));
        assert!(want.relative_l2(&rot) < 2e-3, "{}", want.relative_l2(&rot));
        assert!((rot.integral()[0] - m.integral()[0]).abs() < 1e-3 * m.integral()[0]);
        let back = rot.rotated(&rt, 2);
        assert!(m.relative_l2(&back) < 4e-3);
    }

    #[test]
    fn a_rotated_light_keeps_a_small_suns_energy() {
        use crate::sphere::rotation::axis_angle;
        let n = 128;
        let mut m = SphericalMap::from_fn(n, 1, |d| [0.2 + 0.1 * d[2]; 3]);
        m.rgb[77 * n + 40] = [5000.0; 3];
        let e0 = m.integral()[0];
        let constant = SphericalMap::from_fn(n, 1, |_| [1.0; 3]);
        for k in 0..12 {
            let axis = [0.1 * k as f32, 0.3, 1.0];
            let r = axis_angle(axis, (1.7 + 7.3 * k as f32).to_radians());
            let e = m.rotated(&r, SphericalMap::ROTATION_SAMPLES).integral()[0];
            // The sun is 96 % of the map's energy; the lookups' uneven
            // sampling of its footprint is what could change it, by a few
            // percent with 2×2 lookups a texel and by at most 0.2 % with
            // 8×8 at these angles.
            assert!((e / e0 - 1.0).abs() < 5e-3, "{k}: {e} vs {e0}");
            let c = constant.rotated(&r, SphericalMap::ROTATION_SAMPLES);
            assert!(
                c.rgb.iter().flatten().all(|v| (v - 1.0).abs() < 1e-5),
                "{k}"
            );
        }
    }

    #[test]
    fn interior_lookups_equal_the_wrapped_sum_bit_for_bit() {
        // A map with no structure, so a wrong neighbour or weight shows.
        let mut r = rng(9);
        let mut m = SphericalMap::zeros(16);
        m.rgb.iter_mut().flatten().for_each(|v| *v = r() * 3.0);
        let (mut interior, mut border) = (0, 0);
        for _ in 0..20_000 {
            let d = square_to_sphere([r(), r()]);
            let p = sphere_to_square(d);
            let (fx, fy) = (p[0] * 16.0 - 0.5, p[1] * 16.0 - 0.5);
            let (x0, y0) = (fx.floor(), fy.floor());
            let want = m.lookup_wrapped(x0, y0, fx - x0, fy - y0);
            assert_eq!(m.lookup(d), want, "{d:?}");
            if x0 >= 0.0 && y0 >= 0.0 && x0 <= 14.0 && y0 <= 14.0 {
                interior += 1;
            } else {
                border += 1;
            }
        }
        assert!(interior > 10_000 && border > 1_000, "{interior} {border}");
        // The threaded projection is the sequential one, texel for texel.
        let rot = crate::sphere::rotation::axis_angle([0.3, -1.0, 0.5], 2.1);
        let rt = [
            [rot[0][0], rot[1][0], rot[2][0]],
            [rot[0][1], rot[1][1], rot[2][1]],
            [rot[0][2], rot[1][2], rot[2][2]],
        ];
        let want =
            SphericalMap::from_fn(16, 2, |d| m.lookup(crate::sphere::rotation::apply(&rt, d)));
        let mut seq = SphericalMap::zeros(16);
        for (iy, row) in seq.rgb.chunks_mut(16).enumerate() {
            texel_row(16, 2, iy, row, |d| {
                m.lookup(crate::sphere::rotation::apply(&rt, d))
            });
        }
        assert_eq!(m.rotated(&rot, 2), seq);
        assert_eq!(want, seq);
    }

    #[test]
    fn lookup_reproduces_a_smooth_function() {
        let f = |d: [f32; 3]| [d[0] * 0.5 + 0.5, d[1] * 0.5 + 0.5, d[2] * 0.5 + 0.5];
        let m = SphericalMap::from_fn(64, 1, f);
        let mut r = rng(4);
        for _ in 0..1000 {
            let d = square_to_sphere([r(), r()]);
            let (a, b) = (m.lookup(d), f(d));
            for c in 0..3 {
                // Bilinear error of a linear function on curved texels: O(texel²).
                assert!((a[c] - b[c]).abs() < 0.02, "{d:?}: {a:?} vs {b:?}");
            }
        }
    }
}
