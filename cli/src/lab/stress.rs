//! Numerical stress (`nbf stress`, tests/stress.rs): every method across
//! the light's dynamic range and on extreme maps, the fp16 paths' output
//! (finite, saturation counted), special transport maps (fully occluded,
//! fully open, grazing, a one-texel opening), and the drift of long chains
//! of small light rotations.

use glam::Vec3;

use nbf::basis::{haar, sg, sh};
use nbf::error::Result;
use nbf::kernels::encoder::Encoder;
use nbf::kernels::mlp::{FusedMlp, Items, MlpVariant};
use nbf::kernels::{Precision, Rows};
use nbf::nn::models::Models;
use nbf::precompute::{App, Latents};
use nbf::sphere::octahedral::{self, SphericalMap};
use nbf::sphere::rotation::{Mat3, axis_angle, to_r6};
use nbf::vk::Context;

use nbf::render::methods::{self, Budgets, LightCoefficients, SgFit, ViewCoefficients};
use nbf::render::shading::NeuralShading;

/// The device and the networks every stress table runs, and the MLP kernel
/// shape they run with.
#[derive(Clone, Copy)]
pub struct Nets<'a> {
    pub ctx: &'a Context,
    pub models: &'a Models,
    pub mlp_variant: MlpVariant,
}

/// One method's frame under one stressed light.
#[derive(Clone, Debug)]
pub struct LightRow {
    pub light: String,
    pub method: &'static str,
    /// Σ|frame − GT| / Σ|GT| over the valid pixels and channels.
    pub rel_l1: f64,
    /// NaN or infinite values in the frame (must be 0).
    pub non_finite: usize,
    /// Values the device kernels saturated (fp16 range), counted.
    pub saturated: u32,
}

fn rel_l1(a: &[[f32; 3]], b: &[[f32; 3]], scale: f64) -> (f64, usize) {
    let (mut num, mut den, mut bad) = (0f64, 0f64, 0usize);
    for (x, y) in a.iter().zip(b) {
        for c in 0..3 {
            if !x[c].is_finite() {
                bad += 1;
                continue;
            }
            let g = y[c] as f64 * scale;
            num += (x[c] as f64 - g).abs();
            den += g.abs();
        }
    }
    (num / den.max(1e-300), bad)
}

/// A stressed light: its map, and which ground truth of the view it is
/// (`gt` index into `ViewCoefficients::gt`, times `gt_scale`: a light scaled
/// by s has s times the ground truth, the products being linear).
pub struct StressLight {
    pub label: String,
    pub map: SphericalMap,
    pub gt: usize,
    pub gt_scale: f64,
}

/// Every method at equal storage under each light, on one view's latents
/// (`lat`) and coefficients (`v`, traced with the lights `gt` refers to).
pub fn lights(
    nets: Nets,
    lat: &Latents,
    v: &ViewCoefficients,
    lights: &[StressLight],
    p: Precision,
) -> Result<Vec<LightRow>> {
    let Nets {
        ctx,
        models,
        mlp_variant,
    } = nets;
    let b = Budgets::equal_storage();
    let fit = SgFit::default();
    let mut net = NeuralShading::with_variant(ctx, models, lat, p, mlp_variant)?;
    let mut rows = Vec::new();
    for l in lights {
        let gt = &v.gt[l.gt];
        net.set_light(ctx, &l.map)?;
        let (rgb, _) = net.frame(ctx, None)?;
        let (e, bad) = rel_l1(&rgb, gt, l.gt_scale);
        rows.push(LightRow {
            light: l.label.clone(),
            method: "neural",
            rel_l1: e,
            non_finite: bad,
            saturated: net.take_saturated(ctx)?,
        });
        let lc = LightCoefficients::new(&l.map, &b, fit);
        for basis in methods::Basis::EQUAL_STORAGE {
            let f = basis.frame(ctx, v, &lc, p)?;
            let (e, bad) = rel_l1(&f.rgb, gt, l.gt_scale);
            rows.push(LightRow {
                light: l.label.clone(),
                method: f.method,
                rel_l1: e,
                non_finite: bad,
                saturated: f.saturated,
            });
        }
    }
    Ok(rows)
}

/// The neural frame's per-channel mean under one uniform coloured light,
/// against the ground truth's.
#[derive(Clone, Debug)]
pub struct ColourRow {
    pub colour: [f32; 3],
    /// Means over the valid pixels, per channel.
    pub neural: [f64; 3],
    pub gt: [f64; 3],
}

impl ColourRow {
    /// The largest |neural − GT| / GT over the channels whose light is at
    /// least a tenth of the brightest channel's.
    pub fn worst_lit_error(&self) -> f64 {
        (0..3)
            .filter(|&c| self.colour[c] >= 0.1)
            .map(|c| (self.neural[c] - self.gt[c]).abs() / self.gt[c].abs().max(1e-30))
            .fold(0.0, f64::max)
    }
    /// The largest |neural − GT| of a channel whose light is below a tenth
    /// of the brightest channel's (zero included), over the largest
    /// ground-truth channel (0 when every channel is lit).
    pub fn dark_leak(&self) -> f64 {
        let top = self.gt.iter().fold(0f64, |a, &b| a.max(b.abs())).max(1e-30);
        (0..3)
            .filter(|&c| self.colour[c] < 0.1)
            .map(|c| (self.neural[c] - self.gt[c]).abs() / top)
            .fold(0.0, f64::max)
    }
}

/// The colours the colour check shades with: the pure primaries, two
/// mixtures, white, then `random` seeded saturated colours (one channel
/// often zero).
pub fn check_colours(random: usize, seed: u64) -> Vec<[f32; 3]> {
    let mut v = vec![
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.2, 0.4, 1.0],
        [1.0, 0.6, 0.2],
        [1.0, 1.0, 1.0],
    ];
    let mut s = nbf::hash::Lcg(seed ^ 0x5EED_C010_0000_0001);
    let mut next = move || s.unit() as f32;
    for _ in 0..random {
        let mut c = [next(), next(), next()];
        // Saturate: the smallest channel to zero half the time, else to a
        // tenth of itself.
        let k = (0..3)
            .min_by(|&a, &b| c[a].total_cmp(&c[b]))
            .expect("three");
        c[k] = if next() < 0.5 { 0.0 } else { 0.1 * c[k] };
        let m = c.iter().fold(0f32, |a, &b| a.max(b)).max(1e-6);
        v.push(c.map(|x| x / m));
    }
    v
}

/// The neural frame under uniform lights of each of `colours` against the
/// ground truth, which `v.gt[white]` holds for a uniform white light of
/// radiance 1 (DPI is linear per channel: the coloured light's truth is
/// that frame's channels times the colour).
pub fn colours(
    nets: Nets,
    lat: &Latents,
    v: &ViewCoefficients,
    white: usize,
    colours: &[[f32; 3]],
    p: Precision,
) -> Result<Vec<ColourRow>> {
    let Nets {
        ctx,
        models,
        mlp_variant,
    } = nets;
    let n = models.spec.encoder.map_size;
    let gt = &v.gt[white];
    let count = gt.len().max(1) as f64;
    let mut net = NeuralShading::with_variant(ctx, models, lat, p, mlp_variant)?;
    let mut rows = Vec::new();
    for &c in colours {
        net.set_light(ctx, &SphericalMap::from_fn(n, 1, |_| c))?;
        let (rgb, _) = net.frame(ctx, None)?;
        let mut row = ColourRow {
            colour: c,
            neural: [0.0; 3],
            gt: [0.0; 3],
        };
        for (x, y) in rgb.iter().zip(gt) {
            for k in 0..3 {
                row.neural[k] += x[k] as f64 / count;
                row.gt[k] += y[k] as f64 * c[k] as f64 / count;
            }
        }
        rows.push(row);
    }
    Ok(rows)
}

/// `base` dimmed to `floor` everywhere with one texel (the brightest of
/// `base`'s) raised to `peak`: texels from `floor` to `peak`.
pub fn extreme_light(base: &SphericalMap, floor: f32, peak: f32) -> SphericalMap {
    let mean = base
        .rgb
        .iter()
        .map(|v| (v[0] + v[1] + v[2]) / 3.0)
        .sum::<f32>()
        / base.rgb.len() as f32;
    let mut m = SphericalMap {
        n: base.n,
        rgb: base
            .rgb
            .iter()
            .map(|v| v.map(|x| (x / mean).min(1.0) * floor))
            .collect(),
    };
    let i = base
        .rgb
        .iter()
        .enumerate()
        .max_by(|a, b| (a.1[0] + a.1[1] + a.1[2]).total_cmp(&(b.1[0] + b.1[1] + b.1[2])))
        .map_or(0, |x| x.0);
    m.rgb[i] = [peak; 3];
    m
}

/// A synthetic transport map with a known integral against a light.
pub struct SpecialMap {
    pub name: &'static str,
    pub map: SphericalMap,
}

/// Fully occluded (0), fully open (cos⁺ · albedo/π around +z), grazing
/// (the same around a normal 85° from +z), and a one-texel opening in a
/// fully occluded hemisphere.
pub fn special_maps(n: usize) -> Vec<SpecialMap> {
    let albedo = [0.8f32, 0.6, 0.4];
    let cos_map = |normal: Vec3| {
        SphericalMap::from_fn(n, 2, move |d| {
            let c = Vec3::from(d).dot(normal).max(0.0);
            albedo.map(|a| a * c / std::f32::consts::PI)
        })
    };
    let g = 85f32.to_radians();
    let mut pin = SphericalMap::zeros(n);
    let up = (0..n * n)
        .min_by(|&a, &b| {
            let da = pin.texel_direction(a % n, a / n)[2];
            let db = pin.texel_direction(b % n, b / n)[2];
            db.total_cmp(&da)
        })
        .unwrap_or(0);
    pin.rgb[up] = albedo.map(|a| a / std::f32::consts::PI);
    vec![
        SpecialMap {
            name: "fully occluded",
            map: SphericalMap::zeros(n),
        },
        SpecialMap {
            name: "fully open",
            map: cos_map(Vec3::Z),
        },
        SpecialMap {
            name: "grazing (85 deg)",
            map: cos_map(Vec3::new(g.sin(), 0.0, g.cos())),
        },
        SpecialMap {
            name: "one-texel opening",
            map: pin,
        },
    ]
}

/// A special map's DPI under a light by each method, and the truth.
#[derive(Clone, Debug)]
pub struct SpecialRow {
    pub name: &'static str,
    pub gt: [f64; 3],
    /// (method, RGB): neural on the device; SH, wavelet, SG by the CPU bases.
    pub methods: Vec<(&'static str, [f64; 3])>,
}

/// The special maps through every method under `light` (neural: the maps
/// encoded on the device in precision `p`, the DPI net with the light term).
pub fn special(nets: Nets, light: &SphericalMap, p: Precision) -> Result<Vec<SpecialRow>> {
    let Nets {
        ctx,
        models,
        mlp_variant,
    } = nets;
    let spec = &models.spec;
    let n = spec.encoder.map_size;
    let maps = special_maps(n);
    let k = maps.len();
    // Transport maps: the pixels' encoder.
    let enc = Encoder::new(ctx, &spec.encoder, models.pixel_encoder(), p)?;
    let scratch = enc.scratch(ctx, k)?;
    let flat: Vec<f32> = maps.iter().flat_map(|m| m.map.to_rows()).collect();
    let rows = Rows::upload(ctx, "stress.maps", &flat, k * n * n, 3, p)?;
    let z = Rows::new(ctx, "stress.latents", k, spec.latent, p)?;
    ctx.run(|rec| enc.record(rec, &rows, &scratch, &z))?;
    let zv = z.read(ctx)?;
    let w = z.cols;
    let data = (0..k)
        .flat_map(|i| {
            zv[i * w..i * w + spec.latent]
                .iter()
                .map(|&x| half::f16::from_f32(x))
        })
        .collect();
    let lat = Latents {
        width: k as u32,
        height: 1,
        target: App::Dpi,
        index: (0..k as u32).collect(),
        latent: spec.latent,
        data,
    };
    let mut net = NeuralShading::with_variant(ctx, models, &lat, p, mlp_variant)?;
    net.set_light(ctx, light)?;
    let (rgb, _) = net.frame(ctx, None)?;
    let shb = sh::project(light, methods::SH_DEGREE);
    let hl = haar::project(light);
    let fit = SgFit::default();
    let sgl = [0, 1, 2].map(|c| {
        sg::fit(
            &light.downsample(light.n / fit.light_n.min(light.n)),
            c,
            methods::SG_LOBES,
            fit.light_steps,
        )
    });
    Ok(maps
        .iter()
        .zip(&rgb)
        .map(|(m, nrgb)| {
            let t_sh = sh::project(&m.map, methods::SH_DEGREE);
            let t_h = haar::project(&m.map);
            let t_sg = sg::fit_rgb_fast(&m.map, methods::SG_LOBES, fit.pixel_n, fit.pixel_steps);
            let k = methods::HAAR_DETAILS;
            SpecialRow {
                name: m.name,
                gt: octahedral::dpi(light, &m.map),
                methods: vec![
                    ("neural", nrgb.map(|x| x as f64)),
                    ("sh", [0, 1, 2].map(|c| sh::dpi(&shb[c], &t_sh[c]))),
                    (
                        "wavelet",
                        [0, 1, 2].map(|c| {
                            haar::dpi(
                                &haar::truncate(&hl[c], n, k),
                                &haar::truncate(&t_h[c], n, k),
                            )
                        }),
                    ),
                    ("sg", [0, 1, 2].map(|c| sg::dpi(&sgl[c], &t_sg[c])[c])),
                ],
            }
        })
        .collect())
}

/// Drift of a chain of `steps` rotations by `step_deg` about `axis`
/// against one rotation by the total angle.
#[derive(Clone, Debug)]
pub struct DriftRow {
    pub steps: usize,
    /// Neural: the rotation net applied `steps` times to its own output,
    /// vs the encoding of the rotated map (relative L1 of the latents).
    pub neural_chain: f64,
    /// The rotation net once by the total angle, vs the same encoding.
    pub neural_once: f64,
    /// SH: the coefficients rotated `steps` times vs once (relative L2).
    pub sh_chain: f64,
    /// Wavelets (no coefficient rotation): the map resampled `steps` times
    /// vs once, then both projected and truncated (relative L2 of the kept
    /// coefficients' reconstructions).
    pub wavelet_chain: f64,
}

fn rel_l1_vec(a: &[f32], b: &[f32]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y).abs() as f64).sum();
    let den: f64 = b.iter().map(|y| y.abs() as f64).sum();
    num / den.max(1e-300)
}

/// Rotation chains of `counts` steps of `step_deg` degrees about a tilted axis.
pub fn rotation_drift(
    nets: Nets,
    light: &SphericalMap,
    step_deg: f32,
    counts: &[usize],
) -> Result<Vec<DriftRow>> {
    let Nets {
        ctx,
        models,
        mlp_variant,
    } = nets;
    let spec = &models.spec;
    let n = spec.encoder.map_size;
    let f32p = Precision::F32;
    let enc = Encoder::new(ctx, &spec.encoder, &models.encoder, f32p)?;
    let scratch = enc.scratch(ctx, 1)?;
    let map_rows = Rows::new(ctx, "drift.map", n * n, 3, f32p)?;
    let z = Rows::new(ctx, "drift.z", 1, spec.latent, f32p)?;
    nbf::render::shading::check_light(light, n, "drift light")?;
    // The encoder sees the light normalised by the weights' rule; rotations
    // apply to the normalised map (they commute with its per-channel factors).
    let mut normalized = light.clone();
    models.light_norm.normalize(&mut normalized);
    let encode = |m: &SphericalMap| -> Result<Vec<f32>> {
        let flat: Vec<f32> = m.rgb.iter().flatten().copied().collect();
        map_rows.write(ctx, &flat)?;
        ctx.run(|rec| enc.record(rec, &map_rows, &scratch, &z))?;
        let mut v = z.read(ctx)?;
        v.truncate(spec.latent);
        Ok(v)
    };
    let net = FusedMlp::with_variant(
        ctx,
        &spec.rotation,
        &models.rotation,
        f32p,
        false,
        mlp_variant,
    )?;
    let x = Rows::new(ctx, "drift.in", 1, spec.latent + 6, f32p)?;
    let y = Rows::new(ctx, "drift.out", 1, spec.latent, f32p)?;
    let rotate = |zl: &[f32], r6: [f32; 6]| -> Result<Vec<f32>> {
        let mut v = zl.to_vec();
        v.extend_from_slice(&r6);
        x.write(ctx, &v)?;
        ctx.run(|rec| net.record(rec, &x, &y, Items::All))?;
        let mut out = y.read(ctx)?;
        out.truncate(spec.latent);
        Ok(out)
    };
    let axis = [0.3f32, -0.2, 0.93];
    let z0 = encode(&normalized)?;
    let sh0 = sh::project(light, methods::SH_DEGREE);
    let k = methods::HAAR_DETAILS;
    let mut rows = Vec::new();
    for &count in counts {
        let step = axis_angle(axis, step_deg.to_radians());
        let total = axis_angle(axis, (step_deg * count as f32).to_radians());
        let want = encode(&normalized.rotated(&total, SphericalMap::ROTATION_SAMPLES))?;
        let mut zc = z0.clone();
        for _ in 0..count {
            zc = rotate(&zc, to_r6(&step))?;
        }
        let once = rotate(&z0, to_r6(&total))?;
        let sh_chain = sh_chain_drift(&sh0, &step, &total, count);
        let wavelet_chain = wavelet_chain_drift(light, &step, &total, count, k);
        rows.push(DriftRow {
            steps: count,
            neural_chain: rel_l1_vec(&zc, &want),
            neural_once: rel_l1_vec(&once, &want),
            sh_chain,
            wavelet_chain,
        });
    }
    Ok(rows)
}

/// Relative L2 distance of `a` from `b`.
fn rel_l2(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    (num / den.max(1e-300)).sqrt()
}

/// SH coefficients `sh0` rotated `count` times by `step` against once by
/// `total` (exact rotations: rounding only), the worst channel.
fn sh_chain_drift(sh0: &[Vec<f64>; 3], step: &Mat3, total: &Mat3, count: usize) -> f64 {
    let rs = sh::Rotation::new(&step.map(|r| r.map(|v| v as f64)), methods::SH_DEGREE);
    let rt = sh::Rotation::new(&total.map(|r| r.map(|v| v as f64)), methods::SH_DEGREE);
    let mut shc = sh0.clone();
    for _ in 0..count {
        shc = shc.map(|c| rs.apply(&c));
    }
    let sh_once = sh0.clone().map(|c| rt.apply(&c));
    (0..3)
        .map(|c| rel_l2(&shc[c], &sh_once[c]))
        .fold(0.0, f64::max)
}

/// The wavelets' map resampled `count` times by `step` against once by
/// `total`, each kept to `k` details, the worst channel.
fn wavelet_chain_drift(
    light: &SphericalMap,
    step: &Mat3,
    total: &Mat3,
    count: usize,
    k: usize,
) -> f64 {
    let n = light.n;
    let mut m = light.clone();
    for _ in 0..count {
        m = m.rotated(step, SphericalMap::ROTATION_SAMPLES);
    }
    let once_map = light.rotated(total, SphericalMap::ROTATION_SAMPLES);
    let (hc, ho) = (haar::project(&m), haar::project(&once_map));
    (0..3)
        .map(|c| {
            rel_l2(
                &haar::reconstruct(&haar::truncate(&hc[c], n, k)),
                &haar::reconstruct(&haar::truncate(&ho[c], n, k)),
            )
        })
        .fold(0.0, f64::max)
}
