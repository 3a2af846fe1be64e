//! Per-point latent refinement: with a baked head fixed, each point's
//! latent is moved by its own gradient of the product loss against its own
//! targets under the training lights.
//!
//! A baked scene stores one latent per point and never encodes a point
//! again, so the latent need not be the encoder's output: the encoder's is
//! the starting point, and the few steps here fit it to what the head makes
//! of it. The head, shared by every point, only generalises across points;
//! the refinement spends the point's own 192 numbers on the point. A prior
//! pulls the latent towards the encoder's, and the held-out angles (never
//! seen here) measure what the refinement does to lights it did not fit.
//!
//! Points are refined in fixed chunks, each chunk on one thread with its
//! own trainer, so the result does not depend on the thread count or the
//! machine's load.

use rayon::prelude::*;

use nbf::nn::{MlpSpec, MlpWeights};

use super::data::Rng;
use super::dense::{DenseInput, DenseLoss, DenseTrainer, loss_gradient};

/// How the latents are refined.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefineSettings {
    /// Adam steps per point (0: no refinement).
    pub steps: usize,
    /// Light rows each step reads, drawn from the training rows.
    pub rows_per_step: usize,
    /// Adam's starting learning rate (cosine decay to a tenth).
    pub lr: f64,
    /// Weight of the mean squared distance to the starting latent.
    pub prior: f64,
    pub seed: u64,
}

/// The refinement's default steps: on the built-in teapot, 60 steps take
/// the held-out angles' error most of the way that 120 do (docs/results.md,
/// "Surface bakes").
pub const REFINE_STEPS: usize = 60;

impl Default for RefineSettings {
    fn default() -> Self {
        RefineSettings {
            steps: REFINE_STEPS,
            rows_per_step: 12,
            lr: 1e-3,
            prior: 0.0,
            seed: 1,
        }
    }
}

/// What the refinement reads.
pub struct RefineInputs<'a> {
    pub spec: &'a MlpSpec,
    /// The baked head.
    pub weights: &'a MlpWeights,
    /// The training light rows, rows × `spec.inputs[0]`.
    pub light_rows: &'a [f32],
    /// Per training row, then per point: the point's target (3 values).
    pub targets: &'a [f32],
}

/// Points per chunk: a chunk's step is `POINTS_PER_CHUNK · rows_per_step`
/// rows through the head, large enough for the matrix products to run at
/// speed on one thread.
const POINTS_PER_CHUNK: usize = 32;

/// Refines `latents` (points × the head's per-point width) in place;
/// `progress(done, all)` in points, between groups of chunks.
pub fn refine_latents(
    input: &RefineInputs,
    latents: &mut [f32],
    s: &RefineSettings,
    progress: &mut impl FnMut(usize, usize),
) -> nbf::Result<()> {
    let k0 = input.spec.inputs[0];
    let width = input.spec.input_width() - k0;
    let rows = input.light_rows.len() / k0.max(1);
    let points = latents.len() / width.max(1);
    let bad = |why: String| nbf::Error::InvalidArgument {
        kernel: "latent refinement".into(),
        why,
    };
    if rows == 0 || rows * k0 != input.light_rows.len() || points * width != latents.len() {
        return Err(bad(format!(
            "{} light values and {} latent values for rows of {k0} and latents of {width}",
            input.light_rows.len(),
            latents.len()
        )));
    }
    if input.targets.len() != rows * points * 3 {
        return Err(bad(format!(
            "{} targets for {rows} rows of {points} points",
            input.targets.len()
        )));
    }
    if s.steps == 0 {
        return Ok(());
    }
    // Validates the head once (a chunk's trainer fails the same way).
    DenseTrainer::from_weights(input.spec, input.weights, 0.0)?;
    let group = POINTS_PER_CHUNK * CHUNKS_PER_GROUP;
    for (g, part) in latents.chunks_mut(group * width).enumerate() {
        part.par_chunks_mut(POINTS_PER_CHUNK * width)
            .enumerate()
            .try_for_each(|(c, chunk)| {
                let first = g * group + c * POINTS_PER_CHUNK;
                refine_chunk(input, (first, chunk), (rows, width), s)
            })?;
        progress((g * group + part.len() / width).min(points), points);
    }
    Ok(())
}

/// Chunks refined in parallel between two progress reports.
const CHUNKS_PER_GROUP: usize = 16;

/// Adam over one chunk's latents (points `first ..`).
fn refine_chunk(
    input: &RefineInputs,
    (first, z): (usize, &mut [f32]),
    (rows, width): (usize, usize),
    s: &RefineSettings,
) -> nbf::Result<()> {
    let mut net = DenseTrainer::from_weights(input.spec, input.weights, 0.0)?.single_threaded();
    let points_total = input.targets.len() / (3 * rows);
    let count = z.len() / width;
    let per = s.rows_per_step.clamp(1, rows);
    let n = count * per;
    let z0 = z.to_vec();
    let (mut m, mut v) = (vec![0f32; z.len()], vec![0f32; z.len()]);
    let mut rng = Rng::new(s.seed ^ (first as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let mut order: Vec<u32> = (0..rows as u32).collect();
    let (mut pick, mut rest, mut y) = (vec![0u32; n], vec![0f32; n * width], vec![0f32; n * 3]);
    let (mut d_out, mut d_rest) = (vec![0f32; n * 3], Vec::new());
    let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8f64);
    for step in 0..s.steps {
        // A fresh draw of `per` training rows, shared by the chunk's points.
        for i in 0..per {
            let j = i + rng.below(rows - i);
            order.swap(i, j);
        }
        for (p, zp) in z.chunks(width).enumerate() {
            let point = first + p;
            for (i, &r) in order[..per].iter().enumerate() {
                let row = p * per + i;
                pick[row] = r;
                rest[row * width..][..width].copy_from_slice(zp);
                let t = (r as usize * points_total + point) * 3;
                y[row * 3..][..3].copy_from_slice(&input.targets[t..t + 3]);
            }
        }
        let x = DenseInput::Split {
            first: input.light_rows,
            pick: &pick,
            rest: &rest,
        };
        let out = net.forward(x)?.to_vec();
        loss_gradient(DenseLoss::Relative, &out, &y, 3, &mut d_out);
        net.rest_gradient(x, &d_out, &mut d_rest)?;
        let progress = step as f64 / s.steps as f64;
        let lr = s.lr * (0.1 + 0.45 * (1.0 + (std::f64::consts::PI * progress).cos()));
        let t = (step + 1) as i32;
        let (c1, c2) = (1.0 - b1.powi(t), 1.0 - b2.powi(t));
        // The loss is a mean over the step's n rows; each point's own mean
        // is over its `per` rows: its gradient is the sum times `count`.
        let scale = count as f32;
        let prior = (2.0 * s.prior / width as f64) as f32;
        for p in 0..count {
            for k in 0..width {
                let mut g = 0f32;
                for i in 0..per {
                    g += d_rest[(p * per + i) * width + k];
                }
                let idx = p * width + k;
                g = g * scale + prior * (z[idx] - z0[idx]);
                m[idx] = (b1 as f32) * m[idx] + (1.0 - b1 as f32) * g;
                v[idx] = (b2 as f32) * v[idx] + (1.0 - b2 as f32) * g * g;
                let mh = m[idx] as f64 / c1;
                let vh = v[idx] as f64 / c2;
                z[idx] -= (lr * mh / (vh.sqrt() + eps)) as f32;
            }
        }
    }
    Ok(())
}
