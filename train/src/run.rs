//! A training run's options, its learning-rate schedule and the points of
//! its training curve: what every stage (joint, head, rotation) and the
//! bake share.

use std::path::PathBuf;

#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
    /// Steps between checkpoints (and validation).
    pub every: usize,
    pub out: PathBuf,
    /// Samples per batch of `batch` lights and `batch` pixels.
    pub pairs: Pairs,
    /// Joint stage: the weight of the pooled linear-energy term of the
    /// representation loss ([`super::joint::pooled_energy`]; 0: off).
    pub energy: f32,
    /// Joint stage with a DPI head: a TPI head trains beside it on the
    /// same batch's lights and its pixels' visibility and BRDF maps, so the
    /// encoder sees all three per-pixel kinds (loss 0.05·L_ED + L_DPI +
    /// L_TPI; the shared stage).
    pub with_tpi: bool,
    /// The last fraction of the steps over which the learning rate anneals
    /// to zero ([`lr_at`]; 0: constant): the joint stage and the head stages.
    pub lr_decay: f64,
}

/// A half cosine from `lr` at `frac` 0 down to `floor`·`lr` at 1 (the
/// head stage's annealed tail, the bake's whole budget).
pub fn cosine_lr(lr: f64, frac: f64, floor: f64) -> f64 {
    lr * (floor + (1.0 - floor) * 0.5 * (1.0 + (std::f64::consts::PI * frac).cos()))
}

/// The learning rate of step `step` (0-based) of `steps`: `lr` until the
/// last `decay` fraction of the steps, then a half cosine down to zero at
/// the last step. A constant rate leaves the head stage's error still
/// falling when it stops; annealing it lets the weights settle into the
/// minimum the noise of a constant rate keeps them around. A function of
/// the step alone, so a resumed run follows the same schedule.
pub fn lr_at(lr: f64, step: usize, steps: usize, decay: f64) -> f64 {
    let start = steps as f64 * (1.0 - decay.clamp(0.0, 1.0));
    let s = step as f64;
    if decay <= 0.0 || s < start || steps == 0 {
        return lr;
    }
    cosine_lr(
        lr,
        ((s - start) / (steps as f64 - start).max(1.0)).min(1.0),
        0.0,
    )
}

/// One logged point of the training curve.
#[derive(Clone, Copy, Debug, Default)]
pub struct LogPoint {
    pub step: usize,
    pub loss: f32,
    pub l_ed: f32,
    pub l_dpi: f32,
    /// Mean relative DPI error on the validation pairs (NaN when not measured).
    pub val_dpi: f32,
    /// The shared stage's TPI error on them (NaN when not measured; not in
    /// the curve's csv).
    pub val_tpi: f32,
}

/// Which (light, pixel) combinations of a batch's maps are samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pairs {
    /// Light k with pixel k (validation: fixed pairs).
    Diagonal,
    /// Every light with every pixel: B² samples for the price of encoding
    /// 2B maps (the encoder dominates a step; the head and the targets are
    /// cheap), so the head sees 8× more products at B = 8.
    All,
}
