//! The optimiser state both graph-free trainers (the MLP's
//! [`super::dense::DenseTrainer`], the convolutions'
//! [`super::dense_conv::DenseConvNet`]) keep: per-layer parameters, their
//! gradients and AdamW moments, and the AdamW update over flat buffers.

use rayon::prelude::*;

/// Per-layer (w, b) buffers.
pub type Layers = Vec<(Vec<f32>, Vec<f32>)>;

/// AdamW's settings (decoupled weight decay, as candle's and PyTorch's).
#[derive(Clone, Copy, Debug)]
pub struct AdamSettings {
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// The denominator's epsilon.
    pub eps: f64,
    /// Decoupled weight decay per unit of learning rate.
    pub weight_decay: f64,
}

impl Default for AdamSettings {
    fn default() -> AdamSettings {
        AdamSettings {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-5,
        }
    }
}

/// A network's parameters with their gradients and AdamW moments.
#[derive(Clone, Debug)]
pub struct LayerState {
    /// The parameters per layer (w, b).
    pub params: Layers,
    /// The last backward's gradients, in the same layout.
    pub grads: Layers,
    /// The first moments.
    pub m: Layers,
    /// The second moments.
    pub v: Layers,
}

impl LayerState {
    /// `params` with zero gradients and moments.
    pub fn new(params: Layers) -> LayerState {
        LayerState {
            grads: zeros_like(&params),
            m: zeros_like(&params),
            v: zeros_like(&params),
            params,
        }
    }

    /// Replaces parameters and moments (a checkpoint's); an error naming
    /// `net`, leaving the state as it was, when any length differs from the
    /// parameters'.
    pub fn set(&mut self, net: &str, params: Layers, m: Layers, v: Layers) -> nbf::Result<()> {
        let same = |x: &[(Vec<f32>, Vec<f32>)]| same_shapes(x, &self.params);
        if !(same(&params) && same(&m) && same(&v)) {
            return Err(nbf::Error::InvalidArgument {
                kernel: format!("{net} trainer"),
                why: "a state of other shapes than the network's".into(),
            });
        }
        self.params = params;
        self.m = m;
        self.v = v;
        Ok(())
    }

    /// One AdamW update from the gradients, as update number `step`
    /// (1-based: the bias corrections) at learning rate `lr`.
    pub fn update(&mut self, step: usize, lr: f64, s: &AdamSettings) {
        let c = AdamCoeffs::at(step, lr, (s.beta1, s.beta2), s.eps, s.weight_decay);
        let layers = self
            .params
            .iter_mut()
            .zip(&self.grads)
            .zip(self.m.iter_mut().zip(self.v.iter_mut()));
        for ((p, g), (m, v)) in layers {
            adamw(&mut p.0, &g.0, &mut m.0, &mut v.0, c);
            adamw(&mut p.1, &g.1, &mut m.1, &mut v.1, c);
        }
    }
}

/// One AdamW step's constants (bias corrections at `step`, decay factor).
#[derive(Clone, Copy, Debug)]
pub(crate) struct AdamCoeffs {
    c1: f32,
    c2: f32,
    b1: f32,
    b2: f32,
    lr: f32,
    eps: f32,
    decay: f32,
}

impl AdamCoeffs {
    pub(crate) fn at(step: usize, lr: f64, (beta1, beta2): (f64, f64), eps: f64, wd: f64) -> Self {
        let t = step as i32;
        AdamCoeffs {
            c1: (1.0 - beta1.powi(t)) as f32,
            c2: (1.0 - beta2.powi(t)) as f32,
            b1: beta1 as f32,
            b2: beta2 as f32,
            lr: lr as f32,
            eps: eps as f32,
            decay: (1.0 - lr * wd) as f32,
        }
    }
}

/// AdamW on one flat parameter buffer `p` with gradient `g` and moments
/// `m`, `v` (the rule of candle's [`super::trainer::AdamW`]).
pub(crate) fn adamw(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: AdamCoeffs) {
    let AdamCoeffs {
        c1,
        c2,
        b1,
        b2,
        lr,
        eps,
        decay,
    } = c;
    p.par_chunks_mut(4096)
        .zip(g.par_chunks(4096))
        .zip(m.par_chunks_mut(4096))
        .zip(v.par_chunks_mut(4096))
        .for_each(|(((p, g), m), v)| {
            for i in 0..p.len() {
                m[i] = b1 * m[i] + (1.0 - b1) * g[i];
                v[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
                let upd = (m[i] / c1) / ((v[i] / c2).sqrt() + eps);
                p[i] = p[i] * decay - upd * lr;
            }
        });
}

/// Whether two per-layer (w, b) sets have the same lengths layer by layer.
pub(crate) fn same_shapes(x: &[(Vec<f32>, Vec<f32>)], y: &[(Vec<f32>, Vec<f32>)]) -> bool {
    x.len() == y.len()
        && x.iter()
            .zip(y)
            .all(|(a, b)| a.0.len() == b.0.len() && a.1.len() == b.1.len())
}

pub(crate) fn zeros_like(p: &[(Vec<f32>, Vec<f32>)]) -> Vec<(Vec<f32>, Vec<f32>)> {
    p.iter()
        .map(|(w, b)| (vec![0.0; w.len()], vec![0.0; b.len()]))
        .collect()
}
