//! Spherical Gaussians G(v) = a·exp(λ(μ·v − 1)) (isotropic lobes, RGB
//! amplitude): closed-form integrals, double and triple product integrals of
//! mixtures, and rotation (docs/architecture.md, "Baselines at equal
//! storage"). Storage per lobe: axis 2 (as a direction), sharpness 1,
//! amplitude 1 per channel.

#![allow(clippy::needless_range_loop)] // per-channel math reads clearer indexed

use std::f64::consts::PI;

/// One spherical Gaussian lobe: amplitude · exp(λ(μ·ω − 1)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lobe {
    /// Unit axis μ.
    pub axis: [f64; 3],
    /// Sharpness λ > 0.
    pub sharpness: f64,
    /// RGB amplitude.
    pub amplitude: [f64; 3],
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Lobe {
    /// The lobe's value in direction `d`.
    pub fn eval(&self, d: [f64; 3]) -> [f64; 3] {
        let e = (self.sharpness * (dot(self.axis, d) - 1.0)).exp();
        self.amplitude.map(|a| a * e)
    }

    /// ∫ G dω = 2πa(1 − e^{−2λ})/λ.
    pub fn integral(&self) -> [f64; 3] {
        let l = self.sharpness;
        let k = 2.0 * PI * (-(-2.0 * l).exp_m1()) / l;
        self.amplitude.map(|a| a * k)
    }
}

/// Stored numbers per channel of a J-lobe fit, each channel with its own
/// lobes (axis 2, sharpness 1, amplitude 1): 4J, so J = 16
/// gives the 64 of the equal-storage comparison.
pub fn storage_floats(lobes: usize) -> usize {
    4 * lobes
}

/// The sum of `lobes` in direction `d`.
pub fn eval(lobes: &[Lobe], d: [f64; 3]) -> [f64; 3] {
    let mut s = [0f64; 3];
    for l in lobes {
        let v = l.eval(d);
        for c in 0..3 {
            s[c] += v[c];
        }
    }
    s
}

/// ∫ Π_k exp(λ_k(μ_k·v − 1)) dω = 2π (e^{‖w‖−Σλ} − e^{−‖w‖−Σλ})/‖w‖ with
/// w = Σ λ_k μ_k (the stable form: no e^{+λ} overflow for sharp lobes).
fn product_integral(lobes: &[&Lobe]) -> f64 {
    let mut w = [0f64; 3];
    let mut sum = 0.0;
    for l in lobes {
        for c in 0..3 {
            w[c] += l.sharpness * l.axis[c];
        }
        sum += l.sharpness;
    }
    let n = dot(w, w).sqrt();
    if n < 1e-8 {
        // lim (e^{n} − e^{−n})/n = 2.
        return 4.0 * PI * (-sum).exp();
    }
    2.0 * PI * ((n - sum).exp() - (-n - sum).exp()) / n
}

/// ∫ f g dω of two mixtures, per channel.
pub fn dpi(f: &[Lobe], g: &[Lobe]) -> [f64; 3] {
    let mut s = [0f64; 3];
    for a in f {
        for b in g {
            let k = product_integral(&[a, b]);
            for c in 0..3 {
                s[c] += a.amplitude[c] * b.amplitude[c] * k;
            }
        }
    }
    s
}

/// ∫ f g h dω of three mixtures, per channel.
pub fn tpi(f: &[Lobe], g: &[Lobe], h: &[Lobe]) -> [f64; 3] {
    let mut s = [0f64; 3];
    for a in f {
        for b in g {
            for e in h {
                let k = product_integral(&[a, b, e]);
                for c in 0..3 {
                    s[c] += a.amplitude[c] * b.amplitude[c] * e.amplitude[c] * k;
                }
            }
        }
    }
    s
}

/// The mixture of f(R⁻¹ω): every axis rotated by R.
pub fn rotate(lobes: &[Lobe], r: &[[f64; 3]; 3]) -> Vec<Lobe> {
    lobes
        .iter()
        .map(|l| Lobe {
            axis: [dot(r[0], l.axis), dot(r[1], l.axis), dot(r[2], l.axis)],
            ..*l
        })
        .collect()
}

/// Fits `j` lobes to one channel of a map by Adam on the solid-angle
/// weighted L2 error Σ dω (Σ G − f)², with λ = exp(s) and axes normalised in
/// the forward pass. Initial lobes sit on the brightest texels (at least
/// `2π/j`-ish apart), λ = 8, amplitude = the texel's value. Returns lobes
/// whose amplitude is in `channel` only.
pub fn fit(
    map: &crate::sphere::octahedral::SphericalMap,
    channel: usize,
    j: usize,
    steps: usize,
) -> Vec<Lobe> {
    let n = map.n;
    let dw = crate::sphere::octahedral::texel_solid_angle(n) as f64;
    let dirs: Vec<[f64; 3]> = (0..n * n)
        .map(|i| {
            let d = map.texel_direction(i % n, i / n);
            [d[0] as f64, d[1] as f64, d[2] as f64]
        })
        .collect();
    let f: Vec<f64> = map.rgb.iter().map(|v| v[channel] as f64).collect();
    // Greedy initialisation: brightest texels, not within ~25° of a chosen one.
    let mut order: Vec<usize> = (0..n * n).collect();
    order.sort_by(|&a, &b| f[b].total_cmp(&f[a]));
    let mut init: Vec<usize> = Vec::new();
    for &i in &order {
        if init.len() == j {
            break;
        }
        if init.iter().all(|&k| dot(dirs[i], dirs[k]) < 0.9) {
            init.push(i);
        }
    }
    while init.len() < j {
        init.push(order[init.len()]);
    }
    // Parameters per lobe: u (3), s, a.
    let mut p: Vec<[f64; 5]> = init
        .iter()
        .map(|&i| {
            [
                dirs[i][0],
                dirs[i][1],
                dirs[i][2],
                8f64.ln(),
                f[i].max(1e-6),
            ]
        })
        .collect();
    let (mut m1, mut m2) = (vec![[0f64; 5]; j], vec![[0f64; 5]; j]);
    let (b1, b2, eps): (f64, f64, f64) = (0.9, 0.999, 1e-12);
    let amp_scale = f.iter().fold(0f64, |a, &b| a.max(b.abs())).max(1e-12);
    for step in 1..=steps {
        let mut grad = vec![[0f64; 5]; j];
        let (mut g, mut e, mut cs) = (vec![0f64; j], vec![0f64; j], vec![0f64; j]);
        // Each lobe's |u|, axis and λ once per step (not per texel).
        let lobes: Vec<(f64, [f64; 3], f64)> = p
            .iter()
            .map(|q| {
                let un = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
                (un, [q[0] / un, q[1] / un, q[2] / un], q[3].exp())
            })
            .collect();
        // Lobe values per texel, residuals, gradients.
        for (t, d) in dirs.iter().enumerate() {
            let mut sum = 0.0;
            for (k, (q, &(_, mu, lam))) in p.iter().zip(&lobes).enumerate() {
                cs[k] = dot(mu, *d);
                e[k] = (lam * (cs[k] - 1.0)).exp();
                g[k] = q[4] * e[k];
                sum += g[k];
            }
            let r = 2.0 * dw * (sum - f[t]);
            if r == 0.0 {
                continue;
            }
            for (k, &(un, mu, lam)) in lobes.iter().enumerate() {
                let c = cs[k];
                grad[k][4] += r * e[k];
                grad[k][3] += r * g[k] * lam * (c - 1.0);
                // d/du of μ·d = (d − (μ·d) μ)/|u|
                for a in 0..3 {
                    grad[k][a] += r * g[k] * lam * (d[a] - c * mu[a]) / un;
                }
            }
        }
        let lr_t = 0.02 * (1.0 - b2.powi(step as i32)).sqrt() / (1.0 - b1.powi(step as i32));
        for k in 0..j {
            for a in 0..5 {
                // Amplitudes move on the map's scale, the rest on O(1).
                let scale = if a == 4 { amp_scale } else { 1.0 };
                m1[k][a] = b1 * m1[k][a] + (1.0 - b1) * grad[k][a];
                m2[k][a] = b2 * m2[k][a] + (1.0 - b2) * grad[k][a] * grad[k][a];
                p[k][a] -= lr_t * scale * m1[k][a] / (m2[k][a].sqrt() + eps);
            }
        }
    }
    p.iter()
        .map(|q| {
            let un = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
            let mut amplitude = [0.0; 3];
            amplitude[channel] = q[4];
            Lobe {
                axis: [q[0] / un, q[1] / un, q[2] / un],
                sharpness: q[3].exp(),
                amplitude,
            }
        })
        .collect()
}

/// [`fit`] of each of the three channels, the channels on rayon's threads
/// (each fit is sequential, so the lobes do not depend on the threads).
pub fn fit_channels(
    map: &crate::sphere::octahedral::SphericalMap,
    j: usize,
    steps: usize,
) -> [Vec<Lobe>; 3] {
    let (r, (g, b)) = rayon::join(
        || fit(map, 0, j, steps),
        || rayon::join(|| fit(map, 1, j, steps), || fit(map, 2, j, steps)),
    );
    [r, g, b]
}

/// A cheaper fit for many maps (the per-pixel maps of a view, thousands of
/// them): the lobes' axes and sharpness by [`fit`] on the channel mean
/// downsampled to `fit_n`×`fit_n` (box filtered, `fit_n` divides the map's
/// N), then each channel's amplitudes by non-negative least squares on the
/// same coarse map (the error is quadratic in them: a J×J problem). A map
/// that is 0 everywhere gets J lobes of amplitude 0.
pub fn fit_rgb_fast(
    map: &crate::sphere::octahedral::SphericalMap,
    j: usize,
    fit_n: usize,
    steps: usize,
) -> [Vec<Lobe>; 3] {
    use crate::sphere::octahedral::SphericalMap;
    let coarse = map.downsample(map.n / fit_n.clamp(1, map.n));
    let mean = SphericalMap {
        n: coarse.n,
        rgb: coarse
            .rgb
            .iter()
            .map(|v| [(v[0] + v[1] + v[2]) / 3.0, 0.0, 0.0])
            .collect(),
    };
    let shape = fit(&mean, 0, j, steps);
    let n = coarse.n;
    // Lobe values at the coarse texels (the solid angle is common to every
    // term and cancels).
    let e: Vec<Vec<f64>> = (0..n * n)
        .map(|t| {
            let d = coarse.texel_direction(t % n, t / n).map(|x| x as f64);
            shape
                .iter()
                .map(|l| (l.sharpness * (dot(l.axis, d) - 1.0)).exp())
                .collect()
        })
        .collect();
    let mut g = vec![0f64; j * j];
    for row in &e {
        for a in 0..j {
            for b in 0..j {
                g[a * j + b] += row[a] * row[b];
            }
        }
    }
    let ridge = 1e-9 * (0..j).map(|a| g[a * j + a]).sum::<f64>() / j as f64 + 1e-300;
    for a in 0..j {
        g[a * j + a] += ridge;
    }
    [0, 1, 2].map(|ch| {
        let r: Vec<f64> = (0..j)
            .map(|a| {
                e.iter()
                    .zip(&coarse.rgb)
                    .map(|(row, v)| row[a] * v[ch] as f64)
                    .sum()
            })
            .collect();
        let amps = nnls(&g, &r, j);
        shape
            .iter()
            .zip(amps)
            .map(|(l, a)| {
                let mut amplitude = [0.0; 3];
                amplitude[ch] = a;
                Lobe { amplitude, ..*l }
            })
            .collect()
    })
}

/// Non-negative least squares on the normal equations G a = r (G J×J
/// symmetric positive semidefinite, row-major) by projected Gauss–Seidel:
/// the fitted functions (transport, visibility, BRDF slices, lights) are
/// non-negative, and negative amplitudes from a plain solve ring (dark and
/// coloured lobes) where the coarse fit cannot follow a sharp feature.
fn nnls(g: &[f64], r: &[f64], j: usize) -> Vec<f64> {
    let mut a = vec![0f64; j];
    for _ in 0..200 {
        let mut change = 0f64;
        for k in 0..j {
            let d = g[k * j + k];
            if d <= 0.0 {
                continue;
            }
            let s: f64 = (0..j)
                .filter(|&l| l != k)
                .map(|l| g[k * j + l] * a[l])
                .sum();
            let v = ((r[k] - s) / d).max(0.0);
            change = change.max((v - a[k]).abs() * d.sqrt());
            a[k] = v;
        }
        if change <= 1e-12 * (1.0 + r.iter().fold(0f64, |m, x| m.max(x.abs()))) {
            break;
        }
    }
    if a.iter().all(|v| v.is_finite()) {
        a
    } else {
        vec![0.0; j]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::basis::sh::gauss_legendre;

    fn quad(f: impl Fn([f64; 3]) -> f64) -> f64 {
        // Fine product quadrature; SGs with λ ≤ 40 are resolved to ~1e-9.
        let mut s = 0.0;
        let nphi = 800;
        for (z, w) in gauss_legendre(400) {
            let r = (1.0 - z * z).sqrt();
            for j in 0..nphi {
                let phi = 2.0 * PI * (j as f64 + 0.5) / nphi as f64;
                s += w * 2.0 * PI / nphi as f64 * f([r * phi.cos(), r * phi.sin(), z]);
            }
        }
        s
    }

    fn unit(v: [f64; 3]) -> [f64; 3] {
        let n = dot(v, v).sqrt();
        v.map(|x| x / n)
    }

    fn lobes(seed: u64) -> Vec<Lobe> {
        (0..3)
            .map(|i| {
                let t = (seed * 3 + i) as f64;
                Lobe {
                    axis: unit([t.sin(), (t * 1.7).cos(), (t * 0.3).sin() + 0.2]),
                    sharpness: 2.0 + 12.0 * ((t * 2.3).sin() * 0.5 + 0.5),
                    amplitude: [1.0 + 0.1 * t, 0.5, 2.0],
                }
            })
            .collect()
    }

    #[test]
    fn fast_fit_is_close_to_the_full_fit() {
        use crate::sphere::octahedral::SphericalMap;
        // A transport-like map: cosine lobe around +z, a shadowed wedge,
        // channels scaled by an albedo.
        let m = SphericalMap::from_fn(32, 2, |d| {
            let v = if d[2] > 0.0 && !(d[0] > 0.2 && d[1] > 0.0) {
                d[2]
            } else {
                0.0
            };
            [0.8 * v, 0.5 * v, 0.2 * v]
        });
        let err = |l: &[Vec<Lobe>; 3]| {
            let r = SphericalMap::from_fn(32, 1, |d| {
                let d = d.map(|x| x as f64);
                [0, 1, 2].map(|c| eval(&l[c], d)[c] as f32)
            });
            m.relative_l2(&r)
        };
        let full = [0, 1, 2].map(|c| fit(&m, c, 8, 300));
        let fast = fit_rgb_fast(&m, 8, 16, 150);
        let (ef, eq) = (err(&full), err(&fast));
        assert!(eq < 1.3 * ef + 0.03, "fast {eq} vs full {ef}");
        // The channels keep their albedo ratio.
        let i = fast
            .clone()
            .map(|l| l.iter().map(|x| x.integral()).collect::<Vec<_>>());
        let tot = |c: usize| i[c].iter().map(|v| v[c]).sum::<f64>();
        assert!((tot(2) / tot(0) - 0.25).abs() < 1e-6, "{}", tot(2) / tot(0));
        // A black map: zero amplitudes, no NaN.
        let z = fit_rgb_fast(&SphericalMap::zeros(32), 4, 16, 20);
        assert!(
            z.iter()
                .flatten()
                .all(|l| l.amplitude.iter().all(|a| *a == 0.0))
        );
    }

    #[test]
    fn closed_forms_match_quadrature() {
        let (f, g, h) = (lobes(1), lobes(2), lobes(3));
        for l in &f {
            let want = quad(|d| l.eval(d)[0]);
            assert!(
                (l.integral()[0] - want).abs() < 1e-8 * want,
                "integral {} vs {want}",
                l.integral()[0]
            );
        }
        let want = quad(|d| eval(&f, d)[2] * eval(&g, d)[2]);
        assert!(
            (dpi(&f, &g)[2] - want).abs() < 1e-8 * want,
            "dpi {} vs {want}",
            dpi(&f, &g)[2]
        );
        let want = quad(|d| eval(&f, d)[0] * eval(&g, d)[0] * eval(&h, d)[0]);
        assert!(
            (tpi(&f, &g, &h)[0] - want).abs() < 1e-8 * want,
            "tpi {} vs {want}",
            tpi(&f, &g, &h)[0]
        );
        // A very sharp lobe (λ = 5000, a small sun) stays finite: ∫ ≈ 2πa/λ.
        let sun = Lobe {
            axis: [0.0, 0.0, 1.0],
            sharpness: 5000.0,
            amplitude: [1e5; 3],
        };
        let i = sun.integral()[0];
        assert!(i.is_finite() && (i - 2.0 * PI * 1e5 / 5000.0).abs() < 1e-9 * i);
        let self_dpi = dpi(&[sun], &[sun])[0];
        assert!(
            self_dpi.is_finite() && (self_dpi - 2.0 * PI * 1e10 / 10000.0).abs() < 1e-6 * self_dpi
        );
        // Opposite lobes: the product integral's ‖w‖ = 0 limit.
        let a = Lobe {
            axis: [0.0, 0.0, 1.0],
            sharpness: 3.0,
            amplitude: [1.0; 3],
        };
        let b = Lobe {
            axis: [0.0, 0.0, -1.0],
            ..a
        };
        let want = quad(|d| a.eval(d)[0] * b.eval(d)[0]);
        assert!((dpi(&[a], &[b])[0] - want).abs() < 1e-8 * want);
    }

    #[test]
    fn fitting_recovers_three_known_lobes() {
        let truth = [
            Lobe {
                axis: unit([0.0, 0.0, 1.0]),
                sharpness: 5.0,
                amplitude: [1.0, 0.0, 0.0],
            },
            Lobe {
                axis: unit([1.0, 0.2, -0.3]),
                sharpness: 20.0,
                amplitude: [3.0, 0.0, 0.0],
            },
            Lobe {
                axis: unit([-0.4, -1.0, -0.2]),
                sharpness: 40.0,
                amplitude: [10.0, 0.0, 0.0],
            },
        ];
        let map = crate::sphere::octahedral::SphericalMap::from_fn(64, 2, |d| {
            let v = eval(&truth, [d[0] as f64, d[1] as f64, d[2] as f64])[0] as f32;
            [v, 0.0, 0.0]
        });
        let fitted = fit(&map, 0, 3, 600);
        for t in &truth {
            // The fitted lobe nearest in axis.
            let f = fitted
                .iter()
                .max_by(|a, b| dot(a.axis, t.axis).total_cmp(&dot(b.axis, t.axis)))
                .unwrap();
            let angle = dot(f.axis, t.axis).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(angle < 1.0, "axis off by {angle}°: {f:?} vs {t:?}");
            assert!(
                (f.sharpness / t.sharpness - 1.0).abs() < 0.05,
                "{f:?} vs {t:?}"
            );
            assert!(
                (f.amplitude[0] / t.amplitude[0] - 1.0).abs() < 0.05,
                "{f:?} vs {t:?}"
            );
        }
    }

    #[test]
    fn rotation_rotates_the_function() {
        let f = lobes(4);
        let r32 = crate::sphere::rotation::axis_angle([1.0, 2.0, -0.5], 0.9);
        let r = r32.map(|row| row.map(|v| v as f64));
        let g = rotate(&f, &r);
        for t in 0..50 {
            let t = t as f64;
            let d = unit([t.cos(), (t * 0.7).sin(), (t * 1.3).cos()]);
            let rd = [dot(r[0], d), dot(r[1], d), dot(r[2], d)];
            let (a, b) = (eval(&g, rd), eval(&f, d));
            for c in 0..3 {
                assert!(
                    (a[c] - b[c]).abs() < 1e-5 * b[c].abs().max(1e-3),
                    "{a:?} vs {b:?}"
                );
            }
        }
    }
}
