//! Non-standard 2D Haar wavelets on the N×N octahedral square (N a power of
//! two), orthonormal with respect to the solid-angle measure: since every
//! texel has the same solid angle 4π/N², the orthonormal discrete transform
//! of the texel values times sqrt(4π/N²) gives the continuous coefficients,
//! and ∫ f g dω = Σ f_i g_i exactly for the piecewise-constant maps.
//!
//! Layout (Mallat's non-standard decomposition): a square array of N² values;
//! after the full transform entry (0, 0) is the scaling coefficient and the
//! level-j details of type (horizontal, vertical, diagonal) sit in the
//! quadrants [0,s)×[s,2s), [s,2s)×[0,s), [s,2s)×[s,2s) with s = 2^j.

use crate::sphere::octahedral::{SphericalMap, texel_solid_angle};

/// Forward transform of one channel (N² values, row-major), in place.
pub fn forward(v: &mut [f64], n: usize) {
    assert!(n.is_power_of_two() && v.len() == n * n);
    let mut size = n;
    let mut tmp = vec![0f64; n * n];
    let h = 0.5; // (1/sqrt 2)² for the 2×2 orthonormal step
    while size > 1 {
        let half = size / 2;
        for y in 0..half {
            for x in 0..half {
                let a = v[(2 * y) * n + 2 * x];
                let b = v[(2 * y) * n + 2 * x + 1];
                let c = v[(2 * y + 1) * n + 2 * x];
                let d = v[(2 * y + 1) * n + 2 * x + 1];
                tmp[y * n + x] = (a + b + c + d) * h;
                tmp[y * n + x + half] = (a - b + c - d) * h;
                tmp[(y + half) * n + x] = (a + b - c - d) * h;
                tmp[(y + half) * n + x + half] = (a - b - c + d) * h;
            }
        }
        for y in 0..size {
            v[y * n..y * n + size].copy_from_slice(&tmp[y * n..y * n + size]);
        }
        size = half;
    }
}

/// Inverse of [`forward`], in place.
pub fn inverse(v: &mut [f64], n: usize) {
    assert!(n.is_power_of_two() && v.len() == n * n);
    let mut size = 2;
    let mut tmp = vec![0f64; n * n];
    while size <= n {
        let half = size / 2;
        for y in 0..half {
            for x in 0..half {
                let s = v[y * n + x];
                let hx = v[y * n + x + half];
                let vy = v[(y + half) * n + x];
                let dg = v[(y + half) * n + x + half];
                tmp[(2 * y) * n + 2 * x] = 0.5 * (s + hx + vy + dg);
                tmp[(2 * y) * n + 2 * x + 1] = 0.5 * (s - hx + vy - dg);
                tmp[(2 * y + 1) * n + 2 * x] = 0.5 * (s + hx - vy - dg);
                tmp[(2 * y + 1) * n + 2 * x + 1] = 0.5 * (s - hx - vy + dg);
            }
        }
        for y in 0..size {
            v[y * n..y * n + size].copy_from_slice(&tmp[y * n..y * n + size]);
        }
        size *= 2;
    }
}

/// A sparse approximation of one channel: the scaling coefficient plus the
/// K largest details (value and index), i.e. 1 + 2K stored numbers.
#[derive(Clone, Debug, PartialEq)]
pub struct Sparse {
    /// Map size N (the details index an N×N array).
    pub n: usize,
    /// The scaling coefficient (the channel's mean times 4π).
    pub scaling: f64,
    /// (index into the N² coefficient array, value), sorted by index.
    pub details: Vec<(u32, f64)>,
}

impl Sparse {
    /// Numbers that must be stored (indices count, as in the paper).
    pub fn storage_floats(&self) -> usize {
        1 + 2 * self.details.len()
    }
}

/// Continuous coefficients of each channel of a map (N a power of two).
pub fn project(map: &SphericalMap) -> [Vec<f64>; 3] {
    let n = map.n;
    let scale = (texel_solid_angle(n) as f64).sqrt();
    let mut out = [vec![0f64; n * n], vec![0f64; n * n], vec![0f64; n * n]];
    for (c, o) in out.iter_mut().enumerate() {
        for (i, v) in map.rgb.iter().enumerate() {
            o[i] = v[c] as f64 * scale;
        }
        forward(o, n);
    }
    out
}

/// Keeps the scaling coefficient and the `k` largest-magnitude details.
pub fn truncate(coeffs: &[f64], n: usize, k: usize) -> Sparse {
    let mut idx: Vec<u32> = (1..coeffs.len() as u32).collect();
    idx.sort_by(|&a, &b| {
        coeffs[b as usize]
            .abs()
            .total_cmp(&coeffs[a as usize].abs())
            .then(a.cmp(&b))
    });
    idx.truncate(k);
    idx.sort_unstable();
    Sparse {
        n,
        scaling: coeffs[0],
        details: idx.iter().map(|&i| (i, coeffs[i as usize])).collect(),
    }
}

/// Texel values of one channel from a sparse approximation.
pub fn reconstruct(s: &Sparse) -> Vec<f64> {
    let n = s.n;
    let mut v = vec![0f64; n * n];
    v[0] = s.scaling;
    for &(i, c) in &s.details {
        v[i as usize] = c;
    }
    inverse(&mut v, n);
    let inv = 1.0 / (texel_solid_angle(n) as f64).sqrt();
    v.iter_mut().for_each(|x| *x *= inv);
    v
}

/// Double product integral of two sparse approximations: the sparse dot
/// product (orthonormal basis).
pub fn dpi(a: &Sparse, b: &Sparse) -> f64 {
    let mut s = a.scaling * b.scaling;
    let (mut i, mut j) = (0, 0);
    while i < a.details.len() && j < b.details.len() {
        match a.details[i].0.cmp(&b.details[j].0) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                s += a.details[i].1 * b.details[j].1;
                i += 1;
                j += 1;
            }
        }
    }
    s
}

/// A detail coefficient's place: level l (2^l squares per side), square
/// (x, y), type 0 = horizontal (sign by column half), 1 = vertical (by row
/// half), 2 = diagonal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
struct Place {
    level: u32,
    x: u32,
    y: u32,
    kind: u32,
}

fn place(index: u32, n: usize) -> Place {
    let (row, col) = (index as usize / n, index as usize % n);
    // The largest power of two s <= max(row, col) is the level's block size.
    let s = (row.max(col) + 1).next_power_of_two() / 2;
    let (kind, x, y) = match (row >= s, col >= s) {
        (false, true) => (0, col - s, row),
        (true, false) => (1, col, row - s),
        _ => (2, col - s, row - s),
    };
    Place {
        level: s.trailing_zeros(),
        x: x as u32,
        y: y as u32,
        kind,
    }
}

fn index_of(p: Place, n: usize) -> u32 {
    let s = 1usize << p.level;
    let (row, col) = match p.kind {
        0 => (p.y as usize, p.x as usize + s),
        1 => (p.y as usize + s, p.x as usize),
        _ => (p.y as usize + s, p.x as usize + s),
    };
    (row * n + col) as u32
}

/// Sign of a level-l' wavelet of type `kind` over the quadrant containing
/// the finer square (x, y) at level l > l'.
fn sign(kind: u32, level: u32, x: u32, y: u32, coarse: u32) -> f64 {
    let shift = level - coarse - 1;
    let (qx, qy) = ((x >> shift) & 1, (y >> shift) & 1);
    let plus = match kind {
        0 => qx == 0,
        1 => qy == 0,
        _ => qx == qy,
    };
    if plus { 1.0 } else { -1.0 }
}

/// Triple product integral ∫ f g h dω of three sparse approximations by the
/// Haar tripling theorem (Ng, Ramamoorthi, Hanrahan 2004), in O(K log N).
/// With ψ normalised over solid angle, the non-zero cases are (all over
/// sqrt(4π)): three scaling functions (1); the three distinct wavelet types
/// of one level-l square (2^l per permutation); two identical wavelets and
/// the scaling function (1) or a coarser wavelet whose square contains theirs
/// (±2^l', the sign of the quadrant).
pub fn tpi(f: &Sparse, g: &Sparse, h: &Sparse) -> f64 {
    tripling(f, g, h, |t| t)
}

/// The sum of the magnitudes of [`tpi`]'s terms (what its rounding errors
/// scale with; the device kernel's tolerance).
pub fn tpi_magnitude(f: &Sparse, g: &Sparse, h: &Sparse) -> f64 {
    tripling(f, g, h, f64::abs)
}

/// [`tpi`]'s sum with every term passed through `m` (identity or |·|).
fn tripling(f: &Sparse, g: &Sparse, h: &Sparse, m: fn(f64) -> f64) -> f64 {
    use std::collections::HashMap;
    let n = f.n;
    let maps: [HashMap<u32, f64>; 3] = [f, g, h].map(|s| s.details.iter().copied().collect());
    let scal = [f.scaling, g.scaling, h.scaling];
    let get = |which: usize, p: Place| maps[which].get(&index_of(p, n)).copied().unwrap_or(0.0);
    let mut total = m(scal[0] * scal[1] * scal[2]);
    // Three distinct types on one square: every term has F's type first.
    for (&i, &fv) in &maps[0] {
        let p = place(i, n);
        let others: Vec<u32> = (0..3).filter(|&k| k != p.kind).collect();
        let w = (1u64 << p.level) as f64;
        for (b, c) in [(others[0], others[1]), (others[1], others[0])] {
            total += m(w * fv * get(1, Place { kind: b, ..p }) * get(2, Place { kind: c, ..p }));
        }
    }
    // Two identical wavelets times the third function's value over their square.
    let parent_sum = |which: usize, p: Place| {
        let mut s = m(scal[which]);
        for coarse in 0..p.level {
            let shift = p.level - coarse;
            for kind in 0..3 {
                let v = get(
                    which,
                    Place {
                        level: coarse,
                        x: p.x >> shift,
                        y: p.y >> shift,
                        kind,
                    },
                );
                if v != 0.0 {
                    s += m(v * (1u64 << coarse) as f64 * sign(kind, p.level, p.x, p.y, coarse));
                }
            }
        }
        s
    };
    for (a, b, c) in [(0usize, 1usize, 2usize), (1, 2, 0), (2, 0, 1)] {
        for (&i, &av) in &maps[a] {
            if let Some(&bv) = maps[b].get(&i) {
                total += m(av * bv) * parent_sum(c, place(i, n));
            }
        }
    }
    total / (4.0 * std::f64::consts::PI).sqrt()
}

/// The tripling theorem's "value over a square" of `s`, for every square:
/// for square (x, y) of level l, the scaling coefficient plus the details of
/// the coarser levels whose squares contain it, each times ±2^l' (the sign
/// of the quadrant). Divided by sqrt(4π) it is the value, over that square,
/// of `s` reconstructed from its levels above l. Levels 0 .. log2 n − 1, each
/// 2^l × 2^l squares row-major, level l from (4^l − 1)/3 on: (n² − 1)/3 values.
/// The Haar TPI kernel reads the light's (the same for every pixel) from it.
pub fn square_values(s: &Sparse) -> Vec<f64> {
    let n = s.n;
    if n < 2 {
        return Vec::new();
    }
    let mut dense = vec![0f64; n * n];
    for &(i, v) in &s.details {
        dense[i as usize] = v;
    }
    let base = |l: u32| ((1usize << (2 * l)) - 1) / 3;
    let mut out = vec![0f64; (n * n - 1) / 3];
    out[0] = s.scaling;
    for l in 1..n.trailing_zeros() {
        let side = 1u32 << l;
        for y in 0..side {
            for x in 0..side {
                let (px, py) = (x >> 1, y >> 1);
                let mut v = out[base(l - 1) + (py * (side / 2) + px) as usize];
                for kind in 0..3 {
                    let c = dense[index_of(
                        Place {
                            level: l - 1,
                            x: px,
                            y: py,
                            kind,
                        },
                        n,
                    ) as usize];
                    v += c * (1u64 << (l - 1)) as f64 * sign(kind, l, x, y, l - 1);
                }
                out[base(l) + (y * side + x) as usize] = v;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(n: usize, seed: u32) -> SphericalMap {
        SphericalMap::from_fn(n, 1, |d| {
            let v = (d[0] * 3.0 + seed as f32).sin() * (d[1] * 5.0).cos()
                + 1.5
                + d[2].max(0.0).powi(20) * 50.0;
            [v, v * 0.5, 1.0]
        })
    }

    #[test]
    fn transform_is_orthonormal_and_invertible() {
        let n = 32;
        let m = map(n, 1);
        let c = project(&m);
        // Parseval: Σ c² = ∫ f² dω = (4π/N²) Σ f².
        let dw = texel_solid_angle(n) as f64;
        for ch in 0..3 {
            let energy: f64 = m.rgb.iter().map(|v| (v[ch] as f64).powi(2) * dw).sum();
            let coef: f64 = c[ch].iter().map(|v| v * v).sum();
            assert!(
                (coef - energy).abs() < 1e-9 * energy,
                "channel {ch}: {coef} vs {energy}"
            );
        }
        // The scaling coefficient is ∫ f / sqrt(4π) (texel_solid_angle is an
        // f32, hence the 1e-6).
        let integral = m.integral()[0];
        assert!((c[0][0] - integral / (4.0 * std::f64::consts::PI).sqrt()).abs() < 1e-6 * integral);
        // Dense round trip.
        let s = truncate(&c[0], n, n * n - 1);
        let back = reconstruct(&s);
        for (b, v) in back.iter().zip(&m.rgb) {
            assert!((b - v[0] as f64).abs() < 1e-9);
        }
    }

    /// ∫ f g h dω of the piecewise-constant reconstructions, texel by texel.
    fn brute_tpi(a: &Sparse, b: &Sparse, c: &Sparse) -> f64 {
        let dw = texel_solid_angle(a.n) as f64;
        let (ra, rb, rc) = (reconstruct(a), reconstruct(b), reconstruct(c));
        ra.iter()
            .zip(&rb)
            .zip(&rc)
            .map(|((x, y), z)| x * y * z * dw)
            .sum()
    }

    #[test]
    fn square_values_are_the_coarse_reconstruction() {
        let n = 16;
        let c = project(&map(n, 4));
        let s = truncate(&c[0], n, 40);
        let sq = square_values(&s);
        assert_eq!(sq.len(), (n * n - 1) / 3);
        let norm = (4.0 * std::f64::consts::PI).sqrt();
        for l in 0..n.trailing_zeros() {
            // s without its details of level l and finer.
            let coarse = Sparse {
                details: s
                    .details
                    .iter()
                    .copied()
                    .filter(|&(i, _)| place(i, n).level < l)
                    .collect(),
                ..s.clone()
            };
            let texels = reconstruct(&coarse);
            let side = 1usize << l;
            let cell = n / side;
            for y in 0..side {
                for x in 0..side {
                    let want = sq[((1 << (2 * l)) - 1) / 3 + y * side + x] / norm;
                    // Every texel of the square has that value.
                    for (ty, tx) in [(0, 0), (cell - 1, cell - 1), (cell / 2, 0)] {
                        let got = texels[(y * cell + ty) * n + x * cell + tx];
                        // reconstruct scales by the f32 texel solid angle: 1e-6.
                        assert!(
                            (got - want).abs() < 1e-6 * want.abs().max(1.0),
                            "level {l} ({x},{y}): {got} vs {want}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn place_and_index_are_inverse() {
        let n = 16;
        for i in 1..(n * n) as u32 {
            let p = place(i, n);
            assert_eq!(index_of(p, n), i, "{p:?}");
            assert!(p.x < (1 << p.level) && p.y < (1 << p.level));
        }
    }

    #[test]
    fn tripling_tpi_equals_brute_force() {
        let n = 16;
        let (a, b, c) = (
            project(&map(n, 1)),
            project(&map(n, 2)),
            project(&map(n, 3)),
        );
        // Dense coefficients (every detail kept) and sparse ones (K = 31, 10).
        for k in [n * n - 1, 31, 10] {
            let (sa, sb, sc) = (
                truncate(&a[0], n, k),
                truncate(&b[1], n, k),
                truncate(&c[0], n, k),
            );
            let want = brute_tpi(&sa, &sb, &sc);
            let got = tpi(&sa, &sb, &sc);
            assert!(
                (got - want).abs() < 1e-6 * want.abs(),
                "K={k}: {got} vs {want}"
            );
        }
        // Rough coefficients at every level: random values for all N² entries.
        let mut r = crate::hash::Lcg(1);
        let mut rnd = move || r.unit() - 0.5;
        let rand_sparse = |rnd: &mut dyn FnMut() -> f64| Sparse {
            n,
            scaling: rnd(),
            details: (1..(n * n) as u32).map(|i| (i, rnd())).collect(),
        };
        let (x, y, z) = (
            rand_sparse(&mut rnd),
            rand_sparse(&mut rnd),
            rand_sparse(&mut rnd),
        );
        let want = brute_tpi(&x, &y, &z);
        assert!(
            (tpi(&x, &y, &z) - want).abs() < 1e-6 * want.abs().max(1e-3),
            "{} vs {want}",
            tpi(&x, &y, &z)
        );
    }

    #[test]
    fn truncation_and_sparse_dpi() {
        let n = 64;
        let (a, b) = (project(&map(n, 1)), project(&map(n, 2)));
        // Dense DPI equals the quadrature of the product.
        let (ma, mb) = (map(n, 1), map(n, 2));
        let dw = texel_solid_angle(n) as f64;
        let quad: f64 = ma
            .rgb
            .iter()
            .zip(&mb.rgb)
            .map(|(x, y)| x[0] as f64 * y[0] as f64 * dw)
            .sum();
        let (da, db) = (truncate(&a[0], n, n * n - 1), truncate(&b[0], n, n * n - 1));
        assert!((dpi(&da, &db) - quad).abs() < 1e-9 * quad);
        // K = 31: 64 stored numbers, the largest coefficients are kept and the
        // error is the energy of what was dropped (Parseval).
        let s = truncate(&a[0], n, 31);
        assert_eq!(s.storage_floats(), 63);
        let min_kept = s
            .details
            .iter()
            .map(|d| d.1.abs())
            .fold(f64::INFINITY, f64::min);
        let kept: std::collections::HashSet<u32> = s.details.iter().map(|d| d.0).collect();
        assert!(
            (1..a[0].len() as u32)
                .filter(|i| !kept.contains(i))
                .all(|i| a[0][i as usize].abs() <= min_kept)
        );
        let rec = reconstruct(&s);
        let err: f64 = rec
            .iter()
            .zip(&ma.rgb)
            .map(|(r, v)| (r - v[0] as f64).powi(2) * dw)
            .sum();
        let dropped: f64 = (1..a[0].len() as u32)
            .filter(|i| !kept.contains(i))
            .map(|i| a[0][i as usize].powi(2))
            .sum();
        assert!((err - dropped).abs() < 1e-9 * dropped.max(1e-12));
    }
}
