//! Run time against error (`nbf bench`): the rows of a storage sweep, their
//! summary per method and budget, and the storage a classical basis needs to
//! match a target error.

use std::time::Instant;

use nbf::error::Result;
use nbf::kernels::{MlpVariant, Precision};
use nbf::nn::models::Models;
use nbf::precompute::{App, Latents};
use nbf::render::compare::{frame_image, score};
use nbf::render::methods::{Budgets, LightCoefficients, MethodFrame, SgFit, ViewCoefficients};
use nbf::render::shading::NeuralShading;
use nbf::sphere::octahedral::SphericalMap;
use nbf::vk::Context;

/// One frame of the sweep: a method at a budget, for one scene and light.
#[derive(Clone, Debug)]
pub struct BenchRow {
    pub method: &'static str,
    /// The budget in the method's terms ("degree 7", "31 details", "F16Storage").
    pub config: String,
    pub app: &'static str,
    pub storage_floats: usize,
    pub scene: String,
    pub light: String,
    pub rotation_deg: f32,
    pub dssim: f64,
    pub rel_l1: f64,
    pub psnr: f64,
    pub ms: f64,
    /// Timed on the device (else on the CPU).
    pub device: bool,
}

/// One traced view of a sweep: its latents (for the neural method) and its
/// tracing pass (ground truth under every light variant, the bases'
/// coefficients for `budgets`).
pub struct SweepView<'a> {
    pub scene: &'a str,
    pub app: App,
    pub latents: &'a Latents,
    pub traced: &'a ViewCoefficients,
    pub budgets: &'a Budgets,
    /// The kernel shape the neural frames run with.
    pub mlp_variant: MlpVariant,
}

/// Scores every method on one view: for each light variant (an index into
/// `lights`, a rotation about z in degrees, and that light rotated, whose
/// ground truth is `view.traced.gt` in the same order), the neural method in
/// each of `precisions` (a warm-up frame, then the timed one) and every
/// basis at every budget (each rotating the light by its own rule, in
/// precision `p`), each frame scored against the ground truth. `log` gets
/// one line per light and per variant.
#[allow(clippy::too_many_arguments)]
pub fn sweep_view(
    ctx: &Context,
    models: &Models,
    precisions: &[Precision],
    p: Precision,
    view: &SweepView<'_>,
    lights: &[(String, SphericalMap)],
    variants: &[(usize, f32, SphericalMap)],
    fit: SgFit,
    mut log: impl FnMut(String),
) -> Result<Vec<BenchRow>> {
    let v = view.traced;
    if v.gt.len() != variants.len() {
        return Err(nbf::error::Error::arg(
            "bench",
            format!(
                "{} ground truths for {} light variants",
                v.gt.len(),
                variants.len()
            ),
        ));
    }
    let mut rows = Vec::new();
    let mut nets: Vec<NeuralShading> = precisions
        .iter()
        .map(|&q| NeuralShading::with_variant(ctx, models, view.latents, q, view.mlp_variant))
        .collect::<Result<_>>()?;
    let mut lc_cache: Option<(usize, LightCoefficients)> = None;
    for (vi, (li, deg, rotated)) in variants.iter().enumerate() {
        let (lname, light) = &lights[*li];
        if lc_cache.as_ref().is_none_or(|c| c.0 != *li) {
            let tl = Instant::now();
            lc_cache = Some((*li, LightCoefficients::new(light, view.budgets, fit)));
            for net in nets.iter_mut() {
                net.set_light(ctx, light)?;
            }
            log(format!(
                "  {lname}: light projected and encoded ({:.1} s)",
                tl.elapsed().as_secs_f64()
            ));
        }
        let lc = &lc_cache.as_ref().expect("set above").1;
        let rot = nbf::sphere::rotation::axis_angle([0.0, 0.0, 1.0], deg.to_radians());
        let r6 = (*deg != 0.0).then(|| nbf::sphere::rotation::to_r6(&rot));
        let gt = frame_image(v, &v.gt[vi]);
        let e = nbf::render::output::auto_exposure(&gt);
        let mut frames: Vec<MethodFrame> = Vec::new();
        for net in nets.iter_mut() {
            // Warm-up (pipelines compile on first use), then the timed frame.
            net.light_mut().forget_rotation();
            net.frame(ctx, r6)?;
            net.light_mut().forget_rotation();
            let (rgb, t) = net.frame(ctx, r6)?;
            log(format!(
                "    neural {:?}: rotation net {:.3} ms, light term {:.3} ms, per-pixel MLP {:.3} ms (device)",
                net.precision(),
                t.rotation,
                t.light_term,
                t.per_pixel
            ));
            frames.push(MethodFrame {
                method: "neural",
                config: format!("{:?}", net.precision()),
                storage_floats: models.spec.latent / 3,
                rgb,
                ms: t.light_term + t.per_pixel,
                device: true,
                saturated: net.take_saturated(ctx)?,
            });
        }
        // Each basis rotates the light by its own rule.
        let lr = lc.rotated((*deg != 0.0).then_some((&rot, rotated)));
        for basis in view.budgets.bases() {
            frames.push(basis.frame(ctx, v, &lr, p)?);
        }
        for f in frames {
            let s = score(&frame_image(v, &f.rgb), &gt, e);
            rows.push(BenchRow {
                method: f.method,
                config: f.config,
                app: view.app.name(),
                storage_floats: f.storage_floats,
                scene: view.scene.to_string(),
                light: lname.clone(),
                rotation_deg: *deg,
                dssim: s.dssim,
                rel_l1: s.rel_l1,
                psnr: s.psnr,
                ms: f.ms,
                device: f.device,
            });
        }
        log(format!(
            "    rotated {deg:5.1}°: {} frames scored",
            rows.len()
        ));
    }
    Ok(rows)
}

pub const CSV_HEADER: &str = "method,app,storage_floats,dssim,rel_l1,psnr,ms_per_frame,config,scene,light,rotation_deg,timed_on";

impl BenchRow {
    pub fn csv(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            self.method,
            self.app,
            self.storage_floats,
            self.dssim,
            self.rel_l1,
            self.psnr,
            self.ms,
            self.config,
            self.scene.replace(',', ";"),
            self.light.replace(',', ";"),
            self.rotation_deg,
            if self.device { "device" } else { "cpu" }
        )
    }
}

/// A method at one budget over every scene and light of the sweep.
#[derive(Clone, Debug)]
pub struct Summary {
    pub app: &'static str,
    pub method: &'static str,
    pub config: String,
    pub storage_floats: usize,
    pub frames: usize,
    pub mean_dssim: f64,
    pub mean_rel_l1: f64,
    pub median_ms: f64,
    pub device: bool,
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// Groups rows by (application, method, config), in the order they first appear.
pub fn summarize(rows: &[BenchRow]) -> Vec<Summary> {
    let mut keys: Vec<(&'static str, &'static str, String)> = Vec::new();
    for r in rows {
        if !keys
            .iter()
            .any(|k| k.0 == r.app && k.1 == r.method && k.2 == r.config)
        {
            keys.push((r.app, r.method, r.config.clone()));
        }
    }
    keys.into_iter()
        .map(|(app, m, c)| {
            let g: Vec<&BenchRow> = rows
                .iter()
                .filter(|r| r.app == app && r.method == m && r.config == c)
                .collect();
            let n = g.len() as f64;
            let mut ms: Vec<f64> = g.iter().map(|r| r.ms).collect();
            Summary {
                app,
                method: m,
                storage_floats: g[0].storage_floats,
                frames: g.len(),
                mean_dssim: g.iter().map(|r| r.dssim).sum::<f64>() / n,
                mean_rel_l1: g.iter().map(|r| r.rel_l1).sum::<f64>() / n,
                median_ms: median(&mut ms),
                device: g.iter().all(|r| r.device),
                config: c,
            }
        })
        .collect()
}

/// The storage at which `points` (storage, error; any order) first reach
/// `target` or below, interpolated log-log between the two budgets around
/// the crossing; `None` when no budget reaches it. Errors need not fall
/// monotonically: the first crossing from the smallest storage counts.
pub fn storage_to_match(points: &[(usize, f64)], target: f64) -> Option<f64> {
    let mut p: Vec<(usize, f64)> = points
        .iter()
        .copied()
        .filter(|q| q.1.is_finite() && q.0 > 0)
        .collect();
    p.sort_by_key(|q| q.0);
    let first = p.iter().position(|q| q.1 <= target)?;
    if first == 0 {
        return Some(p[0].0 as f64);
    }
    let ((s0, e0), (s1, e1)) = (p[first - 1], p[first]);
    let (ls0, ls1) = ((s0 as f64).ln(), (s1 as f64).ln());
    let (le0, le1, lt) = (
        e0.max(1e-12).ln(),
        e1.max(1e-12).ln(),
        target.max(1e-12).ln(),
    );
    if le0 == le1 {
        return Some(s1 as f64);
    }
    let t = ((lt - le0) / (le1 - le0)).clamp(0.0, 1.0);
    Some((ls0 + t * (ls1 - ls0)).exp())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn storage_to_match_interpolates_the_first_crossing() {
        // Error halves per doubling: 0.4 at 64, 0.2 at 128, 0.1 at 256.
        let p = [(256, 0.1), (64, 0.4), (128, 0.2)];
        assert_eq!(storage_to_match(&p, 0.5), Some(64.0));
        let s = storage_to_match(&p, 0.2 / 2f64.sqrt()).unwrap();
        assert!((s - 128.0 * 2f64.sqrt()).abs() < 1e-6, "{s}");
        assert_eq!(storage_to_match(&p, 0.05), None);
        // Not monotone: the first crossing counts.
        let q = [(64, 0.3), (128, 0.1), (256, 0.2)];
        assert!(storage_to_match(&q, 0.15).unwrap() < 128.0);
    }

    #[test]
    fn summary_groups_and_takes_medians() {
        let row = |m: &'static str, c: &str, d: f64, ms: f64| BenchRow {
            method: m,
            config: c.into(),
            app: "dpi",
            storage_floats: 64,
            scene: "s".into(),
            light: "l".into(),
            rotation_deg: 0.0,
            dssim: d,
            rel_l1: d,
            psnr: 0.0,
            ms,
            device: true,
        };
        let rows = [
            row("sh", "degree 7", 0.1, 1.0),
            row("sh", "degree 7", 0.3, 5.0),
            row("sh", "degree 7", 0.2, 2.0),
            row("sg", "16 lobes", 0.5, 9.0),
        ];
        let s = summarize(&rows);
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].method, s[0].frames), ("sh", 3));
        assert!((s[0].mean_dssim - 0.2).abs() < 1e-12);
        assert_eq!(s[0].median_ms, 2.0);
        assert_eq!(s[1].median_ms, 9.0);
        assert!(rows[0].csv().split(',').count() == CSV_HEADER.split(',').count());
    }
}

/// Frame-to-frame change of an animation, per frame t ≥ 1: the mean over
/// pixels of |lum(I_t) − lum(I_{t−1})|, relative to the ground truth's mean
/// lit luminance (what flicker looks like: a change the light's motion
/// does not explain), and the temporal error: the mean of
/// |Δ_method − Δ_gt| per pixel, same normalisation.
#[derive(Clone, Debug)]
pub struct Stability {
    pub change: Vec<f64>,
    pub gt_change: Vec<f64>,
    pub temporal_error: f64,
}

fn lum(p: &[f32; 3]) -> f64 {
    0.2126 * p[0] as f64 + 0.7152 * p[1] as f64 + 0.0722 * p[2] as f64
}

/// `frames` and `gt` per frame, per valid pixel (the same pixels in both).
pub fn stability(frames: &[Vec<[f32; 3]>], gt: &[Vec<[f32; 3]>]) -> Stability {
    let lit: Vec<f64> = gt
        .iter()
        .flat_map(|f| f.iter().map(lum))
        .filter(|&l| l > 0.0)
        .collect();
    let norm = (lit.iter().sum::<f64>() / lit.len().max(1) as f64).max(1e-30);
    let (mut change, mut gt_change, mut terr) = (Vec::new(), Vec::new(), 0.0);
    for t in 1..frames.len().min(gt.len()) {
        let px = frames[t].len().max(1) as f64;
        let (mut c, mut g, mut e) = (0.0, 0.0, 0.0);
        for i in 0..frames[t].len() {
            let dm = lum(&frames[t][i]) - lum(&frames[t - 1][i]);
            let dg = lum(&gt[t][i]) - lum(&gt[t - 1][i]);
            c += dm.abs();
            g += dg.abs();
            e += (dm - dg).abs();
        }
        change.push(c / px / norm);
        gt_change.push(g / px / norm);
        terr += e / px / norm;
    }
    let steps = change.len().max(1) as f64;
    Stability {
        change,
        gt_change,
        temporal_error: terr / steps,
    }
}

#[cfg(test)]
mod stability_tests {
    use super::*;

    #[test]
    fn the_ground_truth_has_no_temporal_error_and_flicker_does() {
        let gt: Vec<Vec<[f32; 3]>> = (0..5)
            .map(|t| (0..10).map(|i| [1.0 + 0.1 * (t + i) as f32; 3]).collect())
            .collect();
        let s = stability(&gt, &gt);
        assert_eq!(s.temporal_error, 0.0);
        assert_eq!(s.change, s.gt_change);
        // Alternating ±5 % on top of the truth: flicker the motion does not explain.
        let flick: Vec<Vec<[f32; 3]>> = gt
            .iter()
            .enumerate()
            .map(|(t, f)| {
                let k = if t % 2 == 0 { 1.05 } else { 0.95 };
                f.iter().map(|p| p.map(|v| v * k)).collect()
            })
            .collect();
        let s = stability(&flick, &gt);
        assert!(s.temporal_error > 0.05, "{}", s.temporal_error);
        // A constant 10 % bias is an error, but not a temporal one.
        let biased: Vec<Vec<[f32; 3]>> = gt
            .iter()
            .map(|f| f.iter().map(|p| p.map(|v| v * 1.1)).collect())
            .collect();
        let b = stability(&biased, &gt);
        assert!(
            b.temporal_error < 0.2 * s.temporal_error,
            "{}",
            b.temporal_error
        );
    }
}
