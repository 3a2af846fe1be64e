//! Real spherical harmonics, degrees 0..=L ((L+1)² coefficients per channel;
//! L = 7 gives the paper's 64).
//!
//! Convention: index i = l(l+1) + m; Y_l^0 = K_l^0 P_l^0(cos θ),
//! Y_l^m = √2 K_l^m cos(mφ) P_l^m(cos θ) for m > 0 and
//! √2 K_l^|m| sin(|m|φ) P_l^|m|(cos θ) for m < 0, with
//! K_l^m = √((2l+1)/(4π) · (l−m)!/(l+m)!) and P_l^m the associated Legendre
//! functions without the Condon–Shortley phase. θ is measured from +z,
//! φ = atan2(y, x). Orthonormal on the sphere.

use std::f64::consts::PI;

use crate::sphere::octahedral::{SphericalMap, texel_solid_angle};

/// Number of coefficients of degrees 0..=l_max.
pub fn count(l_max: usize) -> usize {
    (l_max + 1) * (l_max + 1)
}

/// Evaluates every Y_l^m (l ≤ l_max) at the unit direction `d` into `out`.
pub fn eval(l_max: usize, d: [f64; 3], out: &mut [f64]) {
    assert!(out.len() >= count(l_max));
    let z = d[2].clamp(-1.0, 1.0);
    let s = (1.0 - z * z).max(0.0).sqrt();
    let phi = d[1].atan2(d[0]);
    // P_l^m(z) by the standard recurrences, m outer.
    let mut pmm = 1.0; // P_m^m = (2m-1)!! s^m
    for m in 0..=l_max {
        if m > 0 {
            pmm *= (2 * m - 1) as f64 * s;
        }
        let (cm, sm) = ((m as f64 * phi).cos(), (m as f64 * phi).sin());
        let mut p_prev = 0.0;
        let mut p = pmm;
        for l in m..=l_max {
            if l == m + 1 {
                p_prev = pmm;
                p = z * (2 * m + 1) as f64 * pmm;
            } else if l > m + 1 {
                let pn =
                    ((2 * l - 1) as f64 * z * p - (l + m - 1) as f64 * p_prev) / (l - m) as f64;
                p_prev = p;
                p = pn;
            }
            let k = norm(l, m);
            if m == 0 {
                out[l * (l + 1)] = k * p;
            } else {
                out[l * (l + 1) + m] = std::f64::consts::SQRT_2 * k * cm * p;
                out[l * (l + 1) - m] = std::f64::consts::SQRT_2 * k * sm * p;
            }
        }
    }
}

fn norm(l: usize, m: usize) -> f64 {
    // (l-m)!/(l+m)! as a product, to stay finite for l up to ~80.
    let mut r = 1.0f64;
    for k in (l - m + 1)..=(l + m) {
        r /= k as f64;
    }
    ((2 * l + 1) as f64 / (4.0 * PI) * r).sqrt()
}

/// Projects a map onto SH by the equal-area quadrature: c_i = (4π/N²) Σ f Y_i.
/// Returns `count(l_max)` coefficients per channel, channel-major.
pub fn project(map: &SphericalMap, l_max: usize) -> [Vec<f64>; 3] {
    let k = count(l_max);
    let mut c = [vec![0f64; k], vec![0f64; k], vec![0f64; k]];
    let mut y = vec![0f64; k];
    let dw = texel_solid_angle(map.n) as f64;
    for iy in 0..map.n {
        for ix in 0..map.n {
            let d = map.texel_direction(ix, iy);
            eval(l_max, [d[0] as f64, d[1] as f64, d[2] as f64], &mut y);
            let v = map.rgb[iy * map.n + ix];
            for ch in 0..3 {
                let f = v[ch] as f64 * dw;
                for (ci, yi) in c[ch].iter_mut().zip(&y) {
                    *ci += f * yi;
                }
            }
        }
    }
    c
}

/// [`project`] of many maps at once as one matrix product (the basis
/// sampled at the texel centres, weighted by the texel's solid angle, times
/// the maps' channels): for the high degrees of a storage sweep, where the
/// per-texel evaluation of `project` would dominate.
pub struct Projector {
    /// The highest band.
    pub l_max: usize,
    /// The map size it projects.
    pub n: usize,
    /// count(l_max) × N², row-major: dω · Y_i(texel).
    y: Vec<f32>,
}

impl Projector {
    /// The basis of degrees ≤ `l_max` sampled at the texel centres of N×N maps.
    pub fn new(l_max: usize, n: usize) -> Projector {
        let k = count(l_max);
        let n2 = n * n;
        let map = SphericalMap::zeros(n);
        let dw = texel_solid_angle(n) as f64;
        let mut y = vec![0f32; k * n2];
        let mut v = vec![0f64; k];
        for t in 0..n2 {
            let d = map.texel_direction(t % n, t / n);
            eval(l_max, [d[0] as f64, d[1] as f64, d[2] as f64], &mut v);
            for i in 0..k {
                y[i * n2 + t] = (v[i] * dw) as f32;
            }
        }
        Projector { l_max, n, y }
    }

    /// Coefficients of every map, channel-major per map (fp32 products, fp32
    /// sums: a relative error of ~1e-6 · √N² against `project`); groups of
    /// 16 maps on rayon's threads.
    pub fn project(&self, maps: &[SphericalMap]) -> Vec<[Vec<f32>; 3]> {
        use rayon::prelude::*;
        maps.par_chunks(16)
            .flat_map_iter(|c| self.project_group(c))
            .collect()
    }

    fn project_group(&self, maps: &[SphericalMap]) -> Vec<[Vec<f32>; 3]> {
        let (k, n2, m) = (count(self.l_max), self.n * self.n, 3 * maps.len());
        if maps.is_empty() {
            return Vec::new();
        }
        // X: N² × 3·maps (texel-major), C = Y·X: k × 3·maps.
        let mut x = vec![0f32; n2 * m];
        for (j, map) in maps.iter().enumerate() {
            assert_eq!(
                map.n, self.n,
                "a {0}x{0} map for a {1}x{1} projector",
                map.n, self.n
            );
            for (t, v) in map.rgb.iter().enumerate() {
                x[t * m + 3 * j..t * m + 3 * j + 3].copy_from_slice(v);
            }
        }
        let mut c = vec![0f32; k * m];
        // SAFETY: y is k×n2, x is n2×m, c is k×m, all row-major and in bounds.
        unsafe {
            matrixmultiply::sgemm(
                k,
                n2,
                m,
                1.0,
                self.y.as_ptr(),
                n2 as isize,
                1,
                x.as_ptr(),
                m as isize,
                1,
                0.0,
                c.as_mut_ptr(),
                m as isize,
                1,
            );
        }
        (0..maps.len())
            .map(|j| [0, 1, 2].map(|ch| (0..k).map(|i| c[i * m + 3 * j + ch]).collect()))
            .collect()
    }
}

/// Reconstructs the function at `d` from one channel's coefficients.
pub fn reconstruct(coeffs: &[f64], l_max: usize, d: [f64; 3]) -> f64 {
    let mut y = vec![0f64; count(l_max)];
    eval(l_max, d, &mut y);
    coeffs.iter().zip(&y).map(|(a, b)| a * b).sum()
}

/// Double product integral ∫ f g dω = Σ f_i g_i (orthonormality).
pub fn dpi(f: &[f64], g: &[f64]) -> f64 {
    f.iter().zip(g).map(|(a, b)| a * b).sum()
}

/// Gauss–Legendre nodes and weights on [-1, 1] (Newton on P_n), for the exact
/// quadratures the SH tests and Gaunt coefficients need.
pub fn gauss_legendre(n: usize) -> Vec<(f64, f64)> {
    (0..n)
        .map(|i| {
            let mut x = (PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
            let mut dp = 1.0;
            for _ in 0..100 {
                let (mut p0, mut p1) = (1.0, x);
                for k in 2..=n {
                    let p2 = ((2 * k - 1) as f64 * x * p1 - (k - 1) as f64 * p0) / k as f64;
                    p0 = p1;
                    p1 = p2;
                }
                let pn = if n == 0 { 1.0 } else { p1 };
                let pm = if n <= 1 { 1.0 } else { p0 };
                dp = n as f64 * (x * pn - pm) / (x * x - 1.0);
                let dx = pn / dp;
                x -= dx;
                if dx.abs() < 1e-15 {
                    break;
                }
            }
            (x, 2.0 / ((1.0 - x * x) * dp * dp))
        })
        .collect()
}

/// Rotation of SH coefficients, band by band (Ivanic & Ruedenberg 1996,
/// with their 1998 corrections): for a rotation matrix `r` (acting on
/// column vectors), the coefficients of f(R⁻¹ω) are `M_l · c_l` per band.
#[derive(Clone, Debug)]
pub struct Rotation {
    l_max: usize,
    /// Band l: a (2l+1)² row-major matrix indexed by (m + l, n + l).
    bands: Vec<Vec<f64>>,
}

impl Rotation {
    /// The band matrices of the rotation `r` up to degree `l_max`.
    pub fn new(r: &[[f64; 3]; 3], l_max: usize) -> Rotation {
        let mut bands = vec![vec![1.0]];
        if l_max >= 1 {
            // Band 1 in the (y, z, x) order of m = -1, 0, 1.
            let p = [1usize, 2, 0];
            let mut b1 = vec![0f64; 9];
            for i in 0..3 {
                for j in 0..3 {
                    b1[i * 3 + j] = r[p[i]][p[j]];
                }
            }
            bands.push(b1);
        }
        for l in 2..=l_max {
            let size = 2 * l + 1;
            let mut b = vec![0f64; size * size];
            for m in -(l as i64)..=l as i64 {
                for n in -(l as i64)..=l as i64 {
                    let (u, v, w) = uvw(l as i64, m, n);
                    let mut x = 0.0;
                    if u != 0.0 {
                        x += u * p_term(&bands, 0, m, n, l as i64);
                    }
                    if v != 0.0 {
                        x += v * v_term(&bands, m, n, l as i64);
                    }
                    if w != 0.0 {
                        x += w * w_term(&bands, m, n, l as i64);
                    }
                    b[(m + l as i64) as usize * size + (n + l as i64) as usize] = x;
                }
            }
            bands.push(b);
        }
        Rotation { l_max, bands }
    }

    /// Rotates one channel's coefficients.
    pub fn apply(&self, c: &[f64]) -> Vec<f64> {
        let mut out = vec![0f64; count(self.l_max)];
        for l in 0..=self.l_max {
            let size = 2 * l + 1;
            let off = l * l;
            let b = &self.bands[l];
            for i in 0..size {
                out[off + i] = (0..size).map(|j| b[i * size + j] * c[off + j]).sum();
            }
        }
        out
    }
}

fn band(bands: &[Vec<f64>], l: i64, m: i64, n: i64) -> f64 {
    let size = (2 * l + 1) as usize;
    bands[l as usize][(m + l) as usize * size + (n + l) as usize]
}

fn uvw(l: i64, m: i64, n: i64) -> (f64, f64, f64) {
    let d = if m == 0 { 1.0 } else { 0.0 };
    let denom = if n.abs() == l {
        (2 * l * (2 * l - 1)) as f64
    } else {
        ((l + n) * (l - n)) as f64
    };
    let am = m.abs();
    let u = (((l + m) * (l - m)) as f64 / denom).sqrt();
    let v = 0.5 * ((1.0 + d) * ((l + am - 1) * (l + am)) as f64 / denom).sqrt() * (1.0 - 2.0 * d);
    let w = -0.5 * (((l - am - 1) * (l - am)) as f64 / denom).max(0.0).sqrt() * (1.0 - d);
    (u, v, w)
}

fn p_term(bands: &[Vec<f64>], i: i64, a: i64, b: i64, l: i64) -> f64 {
    if b == l {
        band(bands, 1, i, 1) * band(bands, l - 1, a, l - 1)
            - band(bands, 1, i, -1) * band(bands, l - 1, a, -l + 1)
    } else if b == -l {
        band(bands, 1, i, 1) * band(bands, l - 1, a, -l + 1)
            + band(bands, 1, i, -1) * band(bands, l - 1, a, l - 1)
    } else {
        band(bands, 1, i, 0) * band(bands, l - 1, a, b)
    }
}

fn v_term(bands: &[Vec<f64>], m: i64, n: i64, l: i64) -> f64 {
    if m == 0 {
        p_term(bands, 1, 1, n, l) + p_term(bands, -1, -1, n, l)
    } else if m > 0 {
        let d: f64 = if m == 1 { 1.0 } else { 0.0 };
        p_term(bands, 1, m - 1, n, l) * (1.0 + d).sqrt()
            - p_term(bands, -1, -m + 1, n, l) * (1.0 - d)
    } else {
        let d: f64 = if m == -1 { 1.0 } else { 0.0 };
        p_term(bands, 1, m + 1, n, l) * (1.0 - d)
            + p_term(bands, -1, -m - 1, n, l) * (1.0 + d).sqrt()
    }
}

fn w_term(bands: &[Vec<f64>], m: i64, n: i64, l: i64) -> f64 {
    if m > 0 {
        p_term(bands, 1, m + 1, n, l) + p_term(bands, -1, -m - 1, n, l)
    } else {
        p_term(bands, 1, m - 1, n, l) - p_term(bands, -1, -m + 1, n, l)
    }
}

/// Real Gaunt coefficients G_ijk = ∫ Y_i Y_j Y_k dω for degrees ≤ l_max,
/// kept sparse (|G| > 1e-12). Computed with a Gauss–Legendre (in cos θ) ×
/// uniform-φ quadrature that is exact for the degree-3·l_max products.
#[derive(Clone, Debug)]
pub struct Gaunt {
    /// The highest band of the three factors.
    pub l_max: usize,
    /// (i, j, k, G) with i ≤ j ≤ k; symmetric in its indices.
    pub entries: Vec<(u16, u16, u16, f64)>,
}

impl Gaunt {
    /// The coefficients for degrees ≤ `l_max`.
    pub fn new(l_max: usize) -> Gaunt {
        let k = count(l_max);
        let deg = 3 * l_max;
        let nt = deg / 2 + 1;
        let nphi = deg + 1;
        let mut ys: Vec<(f64, Vec<f64>)> = Vec::new();
        for (z, w) in gauss_legendre(nt) {
            let s = (1.0 - z * z).max(0.0).sqrt();
            for j in 0..nphi {
                let phi = 2.0 * PI * (j as f64 + 0.5) / nphi as f64;
                let mut y = vec![0f64; k];
                eval(l_max, [s * phi.cos(), s * phi.sin(), z], &mut y);
                ys.push((w * 2.0 * PI / nphi as f64, y));
            }
        }
        let mut entries = Vec::new();
        for a in 0..k {
            for b in a..k {
                for c in b..k {
                    let g: f64 = ys.iter().map(|(w, y)| w * y[a] * y[b] * y[c]).sum();
                    if g.abs() > 1e-12 {
                        entries.push((a as u16, b as u16, c as u16, g));
                    }
                }
            }
        }
        Gaunt { l_max, entries }
    }

    /// Triple product integral ∫ f g h dω of three band-limited functions.
    pub fn tpi(&self, f: &[f64], g: &[f64], h: &[f64]) -> f64 {
        let mut s = 0.0;
        for &(a, b, c, w) in &self.entries {
            let (a, b, c) = (a as usize, b as usize, c as usize);
            // All distinct orderings of (a, b, c) over (f, g, h).
            let t = if a == b && b == c {
                f[a] * g[a] * h[a]
            } else if a == b {
                f[a] * g[a] * h[c] + f[a] * g[c] * h[a] + f[c] * g[a] * h[a]
            } else if b == c {
                f[a] * g[b] * h[b] + f[b] * g[a] * h[b] + f[b] * g[b] * h[a]
            } else {
                f[a] * (g[b] * h[c] + g[c] * h[b])
                    + f[b] * (g[a] * h[c] + g[c] * h[a])
                    + f[c] * (g[a] * h[b] + g[b] * h[a])
            };
            s += w * t;
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projector_equals_project() {
        let maps: Vec<SphericalMap> = (0..3)
            .map(|s| {
                SphericalMap::from_fn(16, 1, move |d| {
                    [
                        1.0 + d[2] * s as f32,
                        (d[0] * 4.0).sin() + 1.5,
                        d[1].max(0.0).powi(8),
                    ]
                })
            })
            .collect();
        let p = Projector::new(9, 16);
        let got = p.project(&maps);
        for (m, g) in maps.iter().zip(&got) {
            let want = project(m, 9);
            for ch in 0..3 {
                let scale = want[ch].iter().fold(0f64, |a, b| a.max(b.abs()));
                for (a, b) in g[ch].iter().zip(&want[ch]) {
                    // fp32 basis values and sums over 256 texels.
                    assert!((*a as f64 - b).abs() < 1e-5 * scale, "{a} vs {b}");
                }
            }
        }
    }

    /// (direction, weight) of a quadrature exact for polynomials of degree
    /// < 2·nt in cos θ and < nphi in φ harmonics.
    fn quadrature(nt: usize, nphi: usize) -> Vec<([f64; 3], f64)> {
        let mut q = Vec::new();
        for (z, w) in gauss_legendre(nt) {
            let s = (1.0 - z * z).sqrt();
            for j in 0..nphi {
                let phi = 2.0 * PI * (j as f64 + 0.5) / nphi as f64;
                q.push((
                    [s * phi.cos(), s * phi.sin(), z],
                    w * 2.0 * PI / nphi as f64,
                ));
            }
        }
        q
    }

    #[test]
    fn gauss_legendre_is_exact_for_polynomials() {
        let q = gauss_legendre(11);
        for p in 0..22 {
            let got: f64 = q.iter().map(|(x, w)| w * x.powi(p)).sum();
            let want = if p % 2 == 1 {
                0.0
            } else {
                2.0 / (p as f64 + 1.0)
            };
            assert!((got - want).abs() < 1e-13, "x^{p}: {got} vs {want}");
        }
    }

    #[test]
    fn orthonormal_up_to_degree_15() {
        for l_max in [7usize, 15] {
            let k = count(l_max);
            // Products have degree <= 2 l_max: exact with l_max + 1 GL nodes
            // and 2 l_max + 1 (here 2 l_max + 2) uniform φ samples.
            let q = quadrature(l_max + 1, 2 * l_max + 2);
            let mut gram = vec![0f64; k * k];
            let mut y = vec![0f64; k];
            for (d, w) in &q {
                eval(l_max, *d, &mut y);
                for i in 0..k {
                    for j in 0..k {
                        gram[i * k + j] += w * y[i] * y[j];
                    }
                }
            }
            for i in 0..k {
                for j in 0..k {
                    let want = if i == j { 1.0 } else { 0.0 };
                    assert!(
                        (gram[i * k + j] - want).abs() < 1e-10,
                        "L={l_max} <Y{i},Y{j}> = {}",
                        gram[i * k + j]
                    );
                }
            }
        }
    }

    #[test]
    fn rotation_matches_rotate_then_project() {
        for l_max in [7usize, 15] {
            let k = count(l_max);
            let c: Vec<f64> = (0..k)
                .map(|i| ((i * 7919 % 23) as f64 - 11.0) * 0.05)
                .collect();
            let rf = crate::sphere::rotation::axis_angle([0.3, -0.5, 0.8], 1.234);
            let r: [[f64; 3]; 3] = rf.map(|row| row.map(|v| v as f64));
            let rot = Rotation::new(&r, l_max);
            let got = rot.apply(&c);
            // f'(ω) = f(R⁻¹ω) projected with a quadrature exact for degree 2·l_max.
            let q = quadrature(l_max + 1, 2 * l_max + 2);
            let mut want = vec![0f64; k];
            let mut y = vec![0f64; k];
            for (d, w) in &q {
                // R⁻¹ = Rᵀ
                let back = [
                    r[0][0] * d[0] + r[1][0] * d[1] + r[2][0] * d[2],
                    r[0][1] * d[0] + r[1][1] * d[1] + r[2][1] * d[2],
                    r[0][2] * d[0] + r[1][2] * d[1] + r[2][2] * d[2],
                ];
                let f = reconstruct(&c, l_max, back);
                eval(l_max, *d, &mut y);
                for i in 0..k {
                    want[i] += w * f * y[i];
                }
            }
            for i in 0..k {
                // r is f32-accurate (axis_angle), so agreement is to ~1e-6.
                assert!(
                    (got[i] - want[i]).abs() < 1e-5,
                    "L={l_max} coefficient {i}: {} vs {}",
                    got[i],
                    want[i]
                );
            }
        }
    }

    #[test]
    fn gaunt_tpi_matches_quadrature() {
        let l_max = 7;
        let k = count(l_max);
        let gaunt = Gaunt::new(l_max);
        assert!(gaunt.entries.len() > 1000);
        let coeffs = |seed: usize| {
            (0..k)
                .map(|i| (((i + seed) * 7919 % 29) as f64 - 14.0) * 0.03)
                .collect::<Vec<_>>()
        };
        let (f, g, h) = (coeffs(1), coeffs(5), coeffs(11));
        // Direct quadrature of the product of the three reconstructions:
        // degree 21 in cos θ and φ, exact with 11 GL nodes and 22 φ samples.
        let q = quadrature(11, 22);
        let direct: f64 = q
            .iter()
            .map(|(d, w)| {
                w * reconstruct(&f, l_max, *d)
                    * reconstruct(&g, l_max, *d)
                    * reconstruct(&h, l_max, *d)
            })
            .sum();
        let got = gaunt.tpi(&f, &g, &h);
        assert!(
            (got - direct).abs() < 1e-10 * direct.abs().max(1.0),
            "{got} vs {direct}"
        );
        // With h = Y_0 (a constant 1/sqrt(4π)), TPI is DPI / sqrt(4π).
        let mut one = vec![0f64; k];
        one[0] = 1.0;
        let t = gaunt.tpi(&f, &g, &one);
        assert!((t - dpi(&f, &g) / (4.0 * PI).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn known_low_order_values() {
        let mut y = vec![0f64; 4];
        eval(1, [0.0, 0.0, 1.0], &mut y);
        let c0 = 0.5 / PI.sqrt();
        let c1 = (3.0 / (4.0 * PI)).sqrt();
        assert!((y[0] - c0).abs() < 1e-12);
        assert!((y[2] - c1).abs() < 1e-12, "Y_1^0 at +z");
        eval(1, [1.0, 0.0, 0.0], &mut y);
        assert!((y[3] - c1).abs() < 1e-12, "Y_1^1 is c1·x");
        eval(1, [0.0, 1.0, 0.0], &mut y);
        assert!((y[1] - c1).abs() < 1e-12, "Y_1^-1 is c1·y");
    }

    #[test]
    fn projection_recovers_a_band_limited_map_and_dpi_is_the_integral() {
        let l_max = 4;
        let k = count(l_max);
        let truth: Vec<f64> = (0..k).map(|i| ((i * 37 % 11) as f64 - 5.0) * 0.1).collect();
        let map = SphericalMap::from_fn(128, 2, |d| {
            let v = reconstruct(&truth, l_max, [d[0] as f64, d[1] as f64, d[2] as f64]) as f32;
            [v, 2.0 * v, 1.0]
        });
        let c = project(&map, l_max);
        for i in 0..k {
            // Equal-area quadrature on 128² (texel 1.6°): error ~1e-3 for degree 8 products.
            assert!(
                (c[0][i] - truth[i]).abs() < 2e-3,
                "coefficient {i}: {} vs {}",
                c[0][i],
                truth[i]
            );
            assert!((c[1][i] - 2.0 * truth[i]).abs() < 4e-3);
        }
        // DPI of channel 0 with the constant channel 2 is ∫ f.
        let integral = map.integral()[0];
        assert!((dpi(&c[0], &c[2]) - integral).abs() < 1e-3 * integral.abs().max(1.0));
    }
}
